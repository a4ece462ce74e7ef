"""Plan-execution test: is the trajectory-guided policy's *plan* or its *chunk* the better half of the policy?

    dt-gym exp plan-execution --tasks dt_gym/ArxLift-OpenDrawer-v0 dt_gym/ArxLift-CloseDrawer-v0 \\
        --episodes 20 --seed 300000 --out runs/plan_execution

Same seeds, same sampling noise per episode, two controllers of the same policy samples:

* ``chunk`` - execute the policy's own actions (the unrefined ``traj`` variant);
* ``plan`` - execute the policy's planned EE trajectory with a privileged tracking controller: per executed step
  ``h``, the base twist and the gripper come from the chunk's action ``h``, the lift and the arm from Pinocchio IK
  of waypoint ``h`` (mapped from ``B_t`` to the world with the odometry pose at the replan), solved for the base
  pose predicted after the step (:meth:`dt_gym.envs.pybullet.experts.WholeBodyExpert.track`).

If tracking the plan succeeds more often, the plan is worth meeting and refinement should move the chunk toward
it; if less, refinement should trust the chunk. Also reports how closely each controller's executed motion
follows the plan (per-waypoint error). ARX LIFT analogue only (the tracking controller is its expert's). One
resumable cell per (task, controller) in ``OUT/cells/``; writes ``plan_execution.json`` and ``.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["PlanExecutionArgs", "run_controller", "main"]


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


@dataclass
class PlanExecutionArgs(ExperimentArgs):
    """Flags of ``dt-gym exp plan-execution``."""

    out: str = "runs/plan_execution"  # output directory: cells/, plan_execution.json and .md
    episodes: int = 20  # episodes (seeds) per (task, controller)
    tasks: tuple[str, ...] = ("dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")  # ARX LIFT env ids
    bundle: str = ""  # checkpoint bundle ("": the shipped one)
    max_steps: int = 0  # episode step limit (0: the task's own)

    def __post_init__(self):
        super().__post_init__()
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {self.max_steps}")


def main(argv: list[str] | None = None) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.episode_job import checkpoint_digests
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact

    args = parse_experiment_args(PlanExecutionArgs, argv, "dt-gym exp plan-execution", __doc__.split("\n")[0])
    bundle = resolve_bundle(args.bundle or None)
    output = ExperimentOutput(args.out, "plan_execution")
    # one cell per (task, controller), resumed through the experiment store; seeds and step limit define it
    store = output.store({"checkpoints": checkpoint_digests(bundle), "seed": args.seed, "episodes": args.episodes,
                          "max_steps": args.max_steps})
    t0, rows = time.time(), []
    lines = ["| task | controller | success | executed vs plan, mean (mm) | paired vs chunk (McNemar p) |",
             "|---|---|---|---|---|"]
    for task in args.tasks:
        res = {}
        for c in ("chunk", "plan"):
            def work(task=task, c=c):
                return run_controller(task, c, args.episodes, args.seed, bundle,
                                      max_steps=args.max_steps or None), None

            res[c] = store.run(f"{task.split('/')[-1]}__{c}", work)
        if any(r is None for r in res.values()):
            continue  # another process is running one of them; its rerun writes the table
        a = [o["success"] for o in res["chunk"]["episodes"]]
        b = [o["success"] for o in res["plan"]["episodes"]]
        for c, r in res.items():
            pval = "-" if c == "chunk" else f"{mcnemar_exact(a, b):.3f}"
            lines.append(f"| {task.split('/')[-1]} | {c} | {format_rate(r['successes'], len(r['episodes']))} | "
                         f"{r['plan_error']['mean_mm']} | {pval} |")
            rows.append(r)
    md = "\n".join(lines)
    output.write({"args": args.to_dict(), "results": rows, "wall_s": round(time.time() - t0, 1)}, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="plan-execution"))
