"""``dt-gym demo``: DreamTrajectory with the shipped checkpoints on an ARX LIFT task, on CPU, in minutes.

Prints the success of the trajectory-guided policy unrefined, with the paper's refiner and with dt_gym's default
refiner (same seeds, Wilson 95% intervals) and writes, under ``--out``:

* ``dt_episode_0.mp4``: one DT episode, cameras next to the planned / predicted / executed trajectories;
* ``refinement.png``: one replanning step: the plan, the world model's predictions for all N candidates, the
  chosen candidate's prediction and what the robot then executed;
* ``results.json`` / ``results.md``: the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dt_gym.cli_args import nonnegative_int, output_dir, positive_int

__all__ = ["add_arguments", "run", "refinement_figure"]


def refinement_figure(env_id: str, policy, seed: int, path: Path, image_size: int) -> dict:
    """Plan, refine and execute one chunk from the first observation of episode ``seed``; plot it."""
    import gymnasium as gym

    from dt_gym.evaluation.video import plot_trajectories
    from dt_gym.wrappers import ChunkedActionWrapper

    env = ChunkedActionWrapper(gym.make(env_id, image_size=image_size), policy.config.horizon, policy.config.horizon)
    obs, info = env.reset(seed=seed)
    actions, plan = policy.predict_chunk(obs, instruction=info["instruction"], deterministic=True)
    diag = policy.last_diagnostics
    _, _, _, _, step_info = env.step(actions)
    executed = step_info["chunk"]["ee_pose_chunk_local"]
    chosen = int(diag["index"][0])
    pred = diag["predicted"][0]
    plot_trajectories(path, planned=plan, predicted=pred[chosen], executed=executed, candidates=pred,
                      title=f"{env_id.split('/')[-1]}: {pred.shape[0]} candidates, chose #{chosen}")
    env.close()
    err = np.linalg.norm(pred[chosen, :len(executed), :3] - executed[:, :3], axis=-1).mean()
    return {"chosen": chosen, "score_gain": float(diag["gain"][0]),
            "prediction_vs_executed_mean_m": float(err)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="dt_gym/ArxLift-OpenDrawer-v0", help="an ARX LIFT task id")
    p.add_argument("--episodes", type=positive_int, default=10, help="episodes per variant")
    p.add_argument("--checkpoints", default=None, help="checkpoint bundle (default: the shipped one)")
    p.add_argument("--num-envs", type=positive_int, default=2)
    p.add_argument("--seed", type=nonnegative_int, default=100_000, help="first episode seed (unseen in training)")
    p.add_argument("--max-steps", type=positive_int, default=None,
                   help="cut each episode at this many steps (default: the task's limit; a quick look, not a result)")
    p.add_argument("--out", type=output_dir, default="runs/demo")


def run(args: argparse.Namespace) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.envs.errors import check_env
    from dt_gym.evaluation.closed_loop import ablation_markdown, evaluate_variant
    from dt_gym.evaluation.stats import format_rate
    from dt_gym.evaluation.video import EpisodeVideoRecorder
    from dt_gym.policy import DreamTrajectoryPolicy

    check_env(args.env)  # an unknown id or a missing backend: before the checkpoints load
    ckpt = resolve_bundle(args.checkpoints)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for variant in ("traj", "dt_paper", "dt"):  # unrefined, the paper's refiner, dt_gym's default refiner
        policy = DreamTrajectoryPolicy.from_bundle(ckpt, variant)
        size = policy.config.image_size[0]
        rec = EpisodeVideoRecorder(out / f"{variant}_episode", 1) if variant == "dt" else None
        env_kwargs = {"image_size": size, **({"max_episode_steps": args.max_steps} if args.max_steps else {})}
        r = evaluate_variant(policy, args.env, args.episodes, args.seed, args.num_envs, env_kwargs, recorder=rec)
        if rec is not None:
            rec.close()
        results.append(r.to_dict())
        print(f"{variant:>8}: {format_rate(r.successes, len(r.episodes))}   per replanning step (ms): "
              + ", ".join(f"{k} {v:.1f}" for k, v in r.timing_ms.items()))
        if variant == "dt":
            fig = refinement_figure(args.env, policy, args.seed, out / "refinement.png", size)
    md = ablation_markdown(results)
    (out / "results.md").write_text(md + "\n")
    (out / "results.json").write_text(json.dumps({"results": results, "refinement_step": fig}, indent=1))
    print("\n" + md)
    print(f"\nwrote {out / 'dt_episode_0.mp4'}, {out / 'refinement.png'}, {out / 'results.md'}")
    return 0
