"""``dt-gym exp label-spread``: how far labelled data sets lie outside a policy's action normalization.

    dt-gym exp label-spread --policy dt_gym/assets/checkpoints/arx_lift/policy_traj \\
        --data dart=runs/dagger/od/round_00/dart_ArxLift-OpenDrawer.h5 \\
               pure=runs/dagger/od/round_01/dagger_ArxLift-OpenDrawer.h5 --out runs/label_spread

For each named data set (``NAME=FILE[,FILE...]``): its windows, how many have a target entry beyond
``--threshold-sd`` standard deviations of the policy's action normalization, and the mean absolute standardized
entry per action channel (:func:`dt_gym.data.label_spread.label_spread`). ``OUT/label_spread.json`` holds the
numbers, ``OUT/label_spread.md`` the table. ``dt-gym exp dagger`` records the same measure in every round's
summary and warns before fine-tuning on a round past the limit.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dt_gym.cli_args import OneLineParser, UsageError
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_write_text

__all__ = ["main", "spread_table"]


def _parse_data(items: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in items:
        name, sep, files = item.partition("=")
        if not sep or not name or not files:
            raise UsageError(f"--data {item!r}: expected NAME=FILE[,FILE...]")
        if name in out:
            raise UsageError(f"--data: the name {name!r} is given twice")
        paths = files.split(",")
        missing = [p for p in paths if not Path(p).is_file()]
        if missing:
            raise UsageError(f"--data {name}: {missing} do not exist")
        out[name] = paths
    return out


def spread_table(spreads: dict[str, dict]) -> str:
    """A markdown table of :func:`~dt_gym.data.label_spread.label_spread` results, one row per data set."""
    first = next(iter(spreads.values()))
    channels = list(first["mean_abs_z"])
    sd = f"{first['threshold_sd']:g}"
    head = (f"| data | windows | beyond {sd} sd | share | " + " | ".join(f"mean abs z {c}" for c in channels)
            + " |")
    rows = [head, "|" + "---|" * (4 + len(channels))]
    for name, s in spreads.items():
        share = "-" if s["share"] is None else f"{s['share']:.2f}"
        rows.append(f"| {name} | {s['windows']} | {s['beyond']} | {share} | "
                    + " | ".join("-" if s["mean_abs_z"][c] is None else f"{s['mean_abs_z'][c]:.2f}" for c in channels)
                    + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    from dt_gym.checkpoint import read_stats
    from dt_gym.data.label_spread import THRESHOLD_SD, label_spread

    p = OneLineParser(prog="dt-gym exp label-spread", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="policy checkpoint whose action normalization is the reference")
    p.add_argument("--data", nargs="+", required=True, metavar="NAME=FILE[,FILE...]", help="named data sets")
    p.add_argument("--threshold-sd", type=float, default=THRESHOLD_SD, help="standard deviations (default 6)")
    p.add_argument("--out", required=True, help="output folder (label_spread.json, label_spread.md)")
    args = p.parse_args(argv)
    data = _parse_data(args.data)
    policy = Path(args.policy)
    if not (policy / "config.json").is_file():
        raise UsageError(f"--policy {policy}: not a checkpoint directory (no config.json)")
    names = json.loads((policy / "config.json").read_text()).get("embodiment", {}).get("action_names")
    stats = read_stats(policy)
    if "actions" not in stats:
        raise UsageError(f"--policy {policy}: its weights hold no action normalization (normalizer.actions_*)")
    spreads = {name: label_spread(files, stats["actions"], args.threshold_sd, names) for name, files in data.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"policy": str(policy), "threshold_sd": args.threshold_sd, "data": data, "spread": spreads}
    atomic_write_text(out / "label_spread.json", json.dumps(result, indent=1))
    table = spread_table(spreads)
    atomic_write_text(out / "label_spread.md", table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-spread"))
