"""How much noise the odometry puts into chunk-local trajectory labels (a floor for world-model accuracy).

    dt-gym exp label-noise --episodes 5

Labels (``dt_gym.geometry.chunk_targets``) are built from the *estimated* base pose (``info["base_pose"]``,
noisy odometry fused by the Kalman filter), as a real robot must. This script records clean expert episodes and
compares every chunk's labels with the labels the *true* base pose would give: the difference is error that no
world model can remove when it is scored against recorded labels. One resumable cell per task in ``OUT/cells/``
(its per-chunk errors as arrays); writes ``label_noise.json`` and ``.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["LabelNoiseArgs", "label_noise", "main"]

TASKS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


def label_noise(env_id: str, episodes: int, horizon: int = 16, stride: int = 4, seed: int = 0) -> np.ndarray:
    """``(n_chunks, H)`` position differences (m) between estimated-odometry and true-pose labels."""
    import gymnasium as gym

    import dt_gym  # noqa: F401
    from dt_gym.geometry import chunk_targets

    env = gym.make(env_id, obs_mode="state")
    errs = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        expert = env.unwrapped.make_expert(seed=seed + ep)
        rec = {k: [np.asarray(info[k])] for k in ("ee_pose_base", "base_pose", "base_pose_true")}
        while True:
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            for k in rec:
                rec[k].append(np.asarray(info[k]))
            if terminated or truncated or expert.done:
                break
        ee, est, true = (np.asarray(rec[k], np.float64) for k in ("ee_pose_base", "base_pose", "base_pose_true"))
        for t in range(0, len(ee) - horizon - 1, stride):
            a, b = chunk_targets(ee, est, t, horizon), chunk_targets(ee, true, t, horizon)
            errs.append(np.linalg.norm(a[:, :3] - b[:, :3], axis=-1))
    env.close()
    return np.stack(errs)


@dataclass
class LabelNoiseArgs(ExperimentArgs):
    """Flags of ``dt-gym exp label-noise``."""

    out: str = "runs/label_noise"  # output directory: cells/, label_noise.json and .md
    episodes: int = 5  # clean expert episodes per task
    seed: int = 0  # first expert seed
    tasks: tuple[str, ...] = TASKS  # ARX LIFT env ids


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(LabelNoiseArgs, argv, "dt-gym exp label-noise", __doc__.split("\n")[0])
    output = ExperimentOutput(args.out, "label_noise")
    store = output.store({"seed": args.seed, "episodes": args.episodes})  # one cell per task: its (n, H) errors
    lines = ["| task | chunks | label ADE (mm) | label FDE (mm) |", "|---|---|---|---|"]
    rows, all_errs = [], []
    for task in args.tasks:
        key = task.split("/")[-1]

        def work(task=task):
            e = label_noise(task, args.episodes, seed=args.seed)
            return {"task": task, "chunks": len(e), "ade_mm": round(1e3 * float(e.mean()), 3),
                    "fde_mm": round(1e3 * float(e[:, -1].mean()), 3)}, {"errors_m": e}

        row = store.run(key, work)
        if row is None:
            continue  # another process is running it
        all_errs.append(store.arrays(key)["errors_m"])
        rows.append(row)
        lines.append(f"| {key} | {row['chunks']} | {row['ade_mm']:.2f} | {row['fde_mm']:.2f} |")
    if all_errs:
        e = np.concatenate(all_errs)
        lines.append(f"| all | {len(e)} | {1e3 * e.mean():.2f} | {1e3 * e[:, -1].mean():.2f} |")
    md = "\n".join(lines)
    output.write({"args": args.to_dict(), "rows": rows}, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-noise"))
