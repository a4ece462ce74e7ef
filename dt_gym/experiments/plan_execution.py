"""Plan-execution test: is the trajectory-guided policy's *plan* or its *chunk* the better half of the policy?

    python -m dt_gym.experiments.plan_execution --tasks dt_gym/ArxLift-OpenDrawer-v0 dt_gym/ArxLift-CloseDrawer-v0 \\
        --episodes 20 --seed 300000 --out runs/plan_execution

Same seeds, same sampling noise per episode, two controllers of the same policy samples:

* ``chunk`` - execute the policy's own actions (the unrefined ``traj`` variant);
* ``plan`` - execute the policy's planned EE trajectory with a privileged tracking controller: per executed step
  ``h``, the base twist and the gripper come from the chunk's action ``h``, the lift and the arm from Pinocchio IK
  of waypoint ``h`` (mapped from ``B_t`` to the world with the odometry pose at the replan), solved for the base
  pose predicted after the step (:meth:`dt_gym.envs.pybullet.experts.WholeBodyExpert.track`).

If tracking the plan succeeds more often, the plan is worth meeting and refinement should move the chunk toward
it; if less, refinement should trust the chunk. Also reports how closely each controller's executed motion
follows the plan (per-waypoint error). ARX LIFT analogue only (the tracking controller is its expert's).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from dt_gym.cli_args import OneLineParser
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["run_controller", "main"]


def run_controller(task: str, controller: str, episodes: int, seed: int, bundle=None, execute: int = 8,
                   progress: bool = True, max_steps: int | None = None) -> dict:
    """Success and plan-following error of ``controller`` ("chunk" or "plan") over seeds ``seed + i``
    (``max_steps``: a shorter episode limit than the task's, for quick checks)."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    import dt_gym  # noqa: F401  (registers the ids)
    from dt_gym.evaluation.plan_error import PlanErrorTracker
    from dt_gym.geometry import pose_compose, se2_to_pose
    from dt_gym.policy import DreamTrajectoryPolicy

    if controller not in ("chunk", "plan"):
        raise ValueError(f"controller must be 'chunk' or 'plan', got {controller!r}")
    policy = DreamTrajectoryPolicy.from_bundle(bundle, "traj", execute=execute)
    env = gym.make(task, image_size=policy.config.image_size[0],
                   **({} if max_steps is None else {"max_episode_steps": max_steps}))
    base = env.unwrapped
    if not hasattr(base, "make_expert") or not hasattr(base.make_expert(), "track"):
        raise ValueError(f"{task}: the plan-execution test needs an ARX LIFT env (its expert's tracking controller)")
    tracker, outcomes = PlanErrorTracker(policy.config.horizon), []
    for e in tqdm(range(episodes), desc=f"{controller} {task.split('/')[-1]}", disable=not progress, unit="ep"):
        obs, info = env.reset(seed=seed + e)
        expert = base.make_expert()
        policy.reset(seed=seed + e)  # same sampling noise for both controllers
        instruction, done, success, steps = info["instruction"], False, False, 0
        while not done:
            chunk, plan = policy.predict_chunk(obs, instruction=instruction)
            tracker.start(0, info["base_pose"], plan)
            goals = pose_compose(se2_to_pose(np.asarray(info["base_pose"]))[None], plan)  # plan in the world
            for h in range(execute):
                a = chunk[h].astype(np.float32)
                if controller == "plan":
                    a = expert.track(info, goals[h], policy.embodiment.denormalize(a)[:3], float(a[10]))
                obs, _, term, trunc, info = env.step(a)
                tracker.step(0, info["ee_pose_base"], info["base_pose"])
                steps += 1
                if term or trunc:
                    done, success = True, bool(info["is_success"])
                    break
        outcomes.append({"seed": seed + e, "success": success, "steps": steps})
    env.close()
    return {"task": task, "controller": controller, "episodes": outcomes,
            "successes": sum(o["success"] for o in outcomes), "plan_error": tracker.summary()}


def main(argv: list[str] | None = None) -> int:
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact

    p = OneLineParser(prog="dt-gym exp plan-execution", description=__doc__.split("\n")[0])
    p.add_argument("--tasks", nargs="+", default=["dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0"])
    p.add_argument("--bundle", default=None)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=300_000, help="validation seeds (never the held-out 100000+)")
    p.add_argument("--out", default="runs/plan_execution")
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0, rows = time.time(), []
    lines = ["| task | controller | success | executed vs plan, mean (mm) | paired vs chunk (McNemar p) |",
             "|---|---|---|---|---|"]
    for task in args.tasks:
        res = {c: run_controller(task, c, args.episodes, args.seed, args.bundle) for c in ("chunk", "plan")}
        a = [o["success"] for o in res["chunk"]["episodes"]]
        b = [o["success"] for o in res["plan"]["episodes"]]
        for c, r in res.items():
            pval = "-" if c == "chunk" else f"{mcnemar_exact(a, b):.3f}"
            lines.append(f"| {task.split('/')[-1]} | {c} | {format_rate(r['successes'], len(r['episodes']))} | "
                         f"{r['plan_error']['mean_mm']} | {pval} |")
            rows.append(r)
    md = "\n".join(lines)
    (out / "plan_execution.md").write_text(md + "\n")
    (out / "plan_execution.json").write_text(json.dumps({"args": vars(args), "results": rows,
                                                         "wall_s": round(time.time() - t0, 1)}, indent=1))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="plan-execution"))
