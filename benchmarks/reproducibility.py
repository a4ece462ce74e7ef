"""Are episodes reproducible across --num-envs, batching and Ray, and what does Ray buy? From eval results.

    bash scripts/measure_reproducibility.sh          # runs the four evaluations below, then this script
    python benchmarks/reproducibility.py --runs runs/repro --out docs/results/reproducibility

Reads four ``dt-gym eval`` outputs of the same seeds: ``serial`` (``--num-envs 1``), ``ray`` (``--backend ray``, a
local instance with 2 workers), ``exact3`` (``--num-envs 3``, rows planned one at a time: the default) and
``batched3`` (``--num-envs 3 --batch-inference``), plus the wall times the script measured (``speed.json``). An
episode counts as identical when its action digest (every executed action, float32) is equal.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

__all__ = ["compare", "main"]


def _episodes(path: Path) -> dict:
    """An eval output directory's per-episode records, or the copy committed as ``<name>.json``."""
    file = path / "results.json" if path.is_dir() else path.with_suffix(".json")
    results = json.loads(file.read_text())["results"]
    return {(r["variant"], e["seed"]): e for r in results for e in r["per_episode"]}


def compare(a: dict, b: dict) -> dict:
    """Over the episodes both ran: how many are identical (digest), have the same outcome, and each's successes."""
    keys = sorted(set(a) & set(b))
    return {"episodes": len(keys), "identical": sum(a[k]["actions_digest"] == b[k]["actions_digest"] for k in keys),
            "same_outcome": sum(a[k]["success"] == b[k]["success"] for k in keys),
            "successes_a": sum(a[k]["success"] for k in keys), "successes_b": sum(b[k]["success"] for k in keys)}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", default="runs/repro")
    p.add_argument("--out", default=None, help="copy the per-episode results and write reproducibility.md here")
    args = p.parse_args(argv)
    runs = Path(args.runs)
    eps = {name: _episodes(runs / name) for name in ("serial", "ray", "exact3", "batched3")}
    rows = {"ray vs serial": compare(eps["ray"], eps["serial"]),
            "--num-envs 3 vs serial": compare(eps["exact3"], eps["serial"])}
    for variant in sorted({v for v, _ in eps["exact3"]}):
        pick = lambda d, v=variant: {k: e for k, e in d.items() if k[0] == v}  # noqa: E731
        rows[f"--batch-inference vs rows one at a time ({variant}, --num-envs 3)"] = compare(
            pick(eps["batched3"]), pick(eps["exact3"]))
    speed = json.loads((runs / "speed.json").read_text())
    lines = ["| comparison (same seeds) | episodes | identical (action digest) | same outcome "
             "| successes (first / second) |",
             "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['episodes']} | {r['identical']} | {r['same_outcome']} | "
                     f"{r['successes_a']} / {r['successes_b']} |")
    lines += ["", f"Wall time of the same {speed['episodes']} episodes: serial (one env, one thread) "
              f"{speed['serial_s']:.1f} s, local Ray with 2 workers {speed['ray_s']:.1f} s "
              f"({speed['serial_s'] / speed['ray_s']:.2f}x, Ray's start and the workers' imports included)."]
    md = "\n".join(lines)
    print(md)
    if args.out and Path(args.out).resolve() != runs.resolve():
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name in eps:
            shutil.copy(runs / name / "results.json", out / f"{name}.json")
        shutil.copy(runs / "speed.json", out / "speed.json")
        (out / "reproducibility.md").write_text(md + "\n")
    return {"rows": rows, "speed": speed}


if __name__ == "__main__":
    main()
