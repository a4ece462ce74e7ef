"""Cost of one replan of the shipped modular camera policy, as a ratio to one replan of the trajectory-guided policy.

On a real first observation of each ARX LIFT task, times ``ModularCameraPolicy.predict_chunk`` (the frozen image
encoder on both views, the task's object estimator, the state policy) and its parts, each paired with one
``DreamTrajectoryPolicy.predict_chunk`` of the shipped trajectory-guided policy, unrefined (K = 10 Euler steps),
called moments before it; the ratio is taken per pair (``bench_refiner.timed_pairs``: load that drifts on a shared
machine moves both sides). Medians and interquartile ranges of ``--repeats`` pairs after warm-up, one torch thread
by default; ``--out FILE.json`` keeps every raw pair.

Example::

    python benchmarks/bench_modular.py
    python benchmarks/bench_modular.py --repeats 50 --out docs/results/bench_modular/bench_modular.json
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
import torch
from bench_refiner import timed_pairs  # sibling scripts
from bench_world_model import machine_description

__all__ = ["main", "PARTS"]

PARTS = ("replan (all)", "camera features", "estimator", "state policy")
TASK_ENVS = {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
             "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"}


def _task_rows(task: str, modular, image, repeats: int, warmup: int) -> dict:
    """``{"<task> <part>": (row, raw pairs)}`` on the task's first observation (seed 0)."""
    import gymnasium as gym

    env = gym.make(TASK_ENVS[task], image_size=modular.encoder_model.config.image_size[0])
    obs, info = env.reset(seed=0)
    env.close()
    feats = modular.features(obs)
    x = np.concatenate([np.asarray(obs["state"], np.float32)[None], modular.object_state(feats, task)], 1)
    est = modular.estimators[task]

    def reference():
        image.reset()
        image.predict_chunk(obs, instruction=info["instruction"], deterministic=True)

    parts = {"replan (all)": lambda: modular.predict_chunk(obs, task),
             "camera features": lambda: modular.features(obs),
             "estimator": lambda: est.estimate(feats),
             "state policy": lambda: modular.state_policy.predict_chunk(x)}
    out = {}
    for part, fn in parts.items():
        pairs = timed_pairs(fn, reference, repeats, warmup)
        ratios = [b / a for a, b in pairs]
        q1, q3 = np.percentile(ratios, [25, 75])
        out[f"{task} {part}"] = ({"ms": statistics.median(b for _, b in pairs),
                                  "image_policy_ms": statistics.median(a for a, _ in pairs),
                                  "ratio": statistics.median(ratios), "ratio_iqr": [float(q1), float(q3)]},
                                 [[round(a, 4), round(b, 4)] for a, b in pairs])
    return out


def main(argv: list[str] | None = None) -> dict:
    import dt_gym  # noqa: F401  (registers the ids)
    from dt_gym.modular_policy import ModularCameraPolicy
    from dt_gym.policy import DreamTrajectoryPolicy

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None, help="ModularCameraPolicy directory (default: the shipped one)")
    p.add_argument("--tasks", nargs="+", default=list(TASK_ENVS), choices=list(TASK_ENVS))
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="write the rows and every raw pair to this JSON file")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    modular = ModularCameraPolicy.from_pretrained(args.checkpoint)
    image = DreamTrajectoryPolicy.from_bundle(None, "traj")
    rows, raw = {}, {}
    for task in args.tasks:
        for key, (row, pairs) in _task_rows(task, modular, image, args.repeats, args.warmup).items():
            rows[key], raw[key] = row, pairs
    machine = machine_description(torch.device("cpu"))
    lines = [f"Machine: {machine}. {args.repeats} pairs per row after {args.warmup} warm-up pairs.", "",
             "| task | part | modular ms (median) | image policy replan ms (median) | ratio (median) [IQR] |",
             "|---|---|---|---|---|"]
    for key, r in rows.items():
        task, part = key.split(" ", 1)
        lines.append(f"| {task} | {part} | {r['ms']:.2f} | {r['image_policy_ms']:.2f} | {r['ratio']:.3f} "
                     f"[{r['ratio_iqr'][0]:.3f}, {r['ratio_iqr'][1]:.3f}] |")
    print("\n".join(lines))
    result = {"machine": machine, "repeats": args.repeats, "rows": rows, "raw_pairs_ms": raw,
              "markdown": "\n".join(lines)}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
