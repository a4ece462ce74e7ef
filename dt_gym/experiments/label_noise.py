"""How much noise the odometry puts into chunk-local trajectory labels (a floor for world-model accuracy).

    python -m dt_gym.experiments.label_noise --episodes 5

Labels (``dt_gym.geometry.chunk_targets``) are built from the *estimated* base pose (``info["base_pose"]``,
noisy odometry fused by the Kalman filter), as a real robot must. This script records clean expert episodes and
compares every chunk's labels with the labels the *true* base pose would give: the difference is error that no
world model can remove when it is scored against recorded labels.
"""

from __future__ import annotations

import numpy as np

from dt_gym.cli_args import OneLineParser
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["label_noise", "main"]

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


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="dt-gym exp label-noise", description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=5, help="clean expert episodes per task")
    p.add_argument("--tasks", nargs="+", default=list(TASKS))
    args = p.parse_args(argv)
    all_errs = []
    print("| task | chunks | label ADE (mm) | label FDE (mm) |\n|---|---|---|---|")
    for task in args.tasks:
        e = label_noise(task, args.episodes)
        all_errs.append(e)
        print(f"| {task.split('/')[-1]} | {len(e)} | {1e3 * e.mean():.2f} | {1e3 * e[:, -1].mean():.2f} |")
    e = np.concatenate(all_errs)
    print(f"| all | {len(e)} | {1e3 * e.mean():.2f} | {1e3 * e[:, -1].mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-noise"))
