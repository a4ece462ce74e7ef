"""Are the policy's two training labels consistent? The trajectory label vs what the action label really does.

    dt-gym exp label-consistency --tasks dt_gym/ArxLift-OpenDrawer-v0 \\
        dt_gym/ArxLift-CloseDrawer-v0 --episodes 8 --seed 60000 --out runs/label_consistency

A Stage I window starting at ``t`` carries two labels of the same motion: the action chunk ``a_{t:t+H}`` and the
executed EE trajectory in ``B_t`` (:func:`dt_gym.data.windows.window_trajectories`). Windows that run past the
episode end (``pad_end``) repeat the last action and the last pose, so near the end the two labels may disagree:
a repeated *delta* action keeps moving the arm while the repeated pose stands still. This experiment records
scripted-expert episodes the two ways :func:`dt_gym.data.collect.record_episode` can (``cut``: ending at the
success step, as the first release did; ``past_success``: on until the expert's script ends), and for every
padded window replays the padded action label in the simulator from the saved state at ``t`` and measures its EE
trajectory against the trajectory label, over the padded steps (the real ones agree by construction). Per mode it
also reports how far the arm still moves per step at the recording's end.

The first release's policies were trained on ``cut`` recordings with a loss that also counted padded steps; the
planned trajectory then lagged the chunk along the approach axis (docs/results.md, "Why the plan was off").
One resumable cell per task in ``OUT/cells/``; writes ``label_consistency.json`` and ``.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["LabelConsistencyArgs", "padded_window_gaps", "run", "main"]

MODES = ("cut", "past_success")


def _record(env, seed: int, past_success: bool):
    """One clean expert episode with a simulator snapshot before every action: ``(Episode, snapshots)``."""
    from dt_gym.data.episode import Episode

    base = env.unwrapped
    obs, info = env.reset(seed=seed)
    expert = base.make_expert(noise=None, seed=seed)
    snaps, acts, ee, bp, success = [], [], [info["ee_pose_base"]], [info["base_pose"]], []
    while True:
        snaps.append(base.save_state())
        a = np.asarray(expert.act(obs, info), dtype=np.float32)
        obs, _, terminated, truncated, info = env.step(a)
        acts.append(a)
        ee.append(info["ee_pose_base"])
        bp.append(info["base_pose"])
        success.append(bool(info.get("is_success", False)))
        # record_episode's stopping rule: success ends a cut recording; past_success goes on to the script's end
        ended = terminated and not (past_success and info.get("is_success", False))
        if ended or truncated or expert.done:
            break
    T = len(acts)
    ep = Episode(state=np.zeros((T + 1, 1), np.float32), actions=np.stack(acts),
                 ee_pose_base=np.asarray(ee, np.float64), base_pose=np.asarray(bp, np.float64),
                 success=np.asarray(success), instruction=info.get("instruction", ""))
    return ep, snaps


def _replay_xyz(env, snapshot, actions: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """``(H, 3)`` EE positions in ``B_t`` (``anchor``) after each of ``actions``, replayed from ``snapshot``."""
    from dt_gym.geometry import base_to_world, to_chunk_local

    base = env.unwrapped
    base.restore_state(snapshot)
    ee, bp = [], []
    for a in actions:
        info = base.step_physics(a)
        ee.append(info["ee_pose_base"])
        bp.append(info["base_pose"])
    world = base_to_world(np.asarray(ee, np.float64), np.asarray(bp, np.float64))
    return to_chunk_local(world, anchor)[:, :3]


def padded_window_gaps(env, ep, snaps, horizon: int = 16) -> dict:
    """Trajectory label vs replayed action label on the padded steps of every padded window of ``ep``.

    Returns ``gap_m`` ``(n,)`` mean xyz distance per padded window (m), ``bias_m`` ``(n, 3)`` mean label - replay
    offset in ``B_t`` and ``padded`` ``(n,)`` the number of padded steps of each window.
    """
    from dt_gym.data.windows import window_trajectories

    T = ep.num_steps
    starts = np.arange(max(T - horizon + 1, 0), T)
    labels = window_trajectories(ep, starts, horizon)[..., :3]  # (n, H, 3), all padded windows in one call
    gaps, biases, padded = [], [], []
    for t, label in zip(starts, labels):
        steps = np.minimum(t + np.arange(horizon), T - 1)  # WindowDataset's padded action label
        replay = _replay_xyz(env, snaps[t], ep.actions[steps], ep.base_pose[t])
        pad = t + np.arange(horizon) >= T  # the steps past the recording's end
        d = label[pad] - replay[pad]
        gaps.append(float(np.linalg.norm(d, axis=-1).mean()))
        biases.append(d.mean(0))
        padded.append(int(pad.sum()))
    return {"gap_m": np.asarray(gaps), "bias_m": np.asarray(biases).reshape(-1, 3), "padded": np.asarray(padded)}


def run(tasks: list[str], episodes: int, seed: int, horizon: int = 16, progress: bool = True) -> list[dict]:
    import gymnasium as gym
    from tqdm.auto import tqdm

    import dt_gym  # noqa: F401  (registers the ids)
    from dt_gym.geometry import base_to_world

    rows = []
    for task in tasks:
        env = gym.make(task, obs_mode="state")
        if not all(hasattr(env.unwrapped, m) for m in ("save_state", "restore_state", "step_physics", "make_expert")):
            raise ValueError(f"{task}: needs an env with a scripted expert, save_state/restore_state and step_physics")
        for mode in MODES:
            gaps, biases, end_speed, lengths = [], [], [], []
            for e in tqdm(range(episodes), desc=f"{mode} {task.split('/')[-1]}", disable=not progress, unit="ep"):
                ep, snaps = _record(env, seed + e, past_success=mode == "past_success")
                r = padded_window_gaps(env, ep, snaps, horizon)
                gaps.append(r["gap_m"][r["padded"] >= horizon // 2])  # windows at least half padded
                biases.append(r["bias_m"][r["padded"] >= horizon // 2])
                world = base_to_world(ep.ee_pose_base, ep.base_pose)[:, :3]
                end_speed.append(float(np.linalg.norm(world[-1] - world[-2])))  # m per step at the end
                lengths.append(ep.num_steps)
            g, b = np.concatenate(gaps), np.concatenate(biases)
            rows.append({"task": task, "mode": mode, "episodes": episodes, "mean_length": float(np.mean(lengths)),
                         "windows": int(len(g)), "gap_mm": 1e3 * float(g.mean()),
                         "gap_p90_mm": 1e3 * float(np.percentile(g, 90)),
                         "bias_mm": [round(1e3 * float(v), 1) for v in b.mean(0)],
                         "end_speed_mm_per_step": 1e3 * float(np.mean(end_speed))})
        env.close()
    return rows


def to_markdown(rows: list[dict]) -> str:
    lines = ["| task | recording | mean length | windows (>= half padded) | label gap (mm) mean / p90 | "
             "label - replay bias x, y, z in B_t (mm) | EE speed at the end (mm/step) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task'].split('/')[-1]} | {r['mode']} | {r['mean_length']:.0f} | {r['windows']} | "
                     f"{r['gap_mm']:.1f} / {r['gap_p90_mm']:.1f} | {', '.join(f'{v:+.1f}' for v in r['bias_mm'])}"
                     f" | {r['end_speed_mm_per_step']:.1f} |")
    return "\n".join(lines) + "\n"


@dataclass
class LabelConsistencyArgs(ExperimentArgs):
    """Flags of ``dt-gym exp label-consistency``."""

    out: str = "runs/label_consistency"  # output directory: cells/, label_consistency.json and .md
    episodes: int = 8  # clean expert episodes per task and recording mode
    seed: int = 60_000  # first expert seed
    tasks: tuple[str, ...] = ("dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0",
                              "dt_gym/ArxLift-PickPlace-v0")  # ARX LIFT env ids
    horizon: int = 16  # chunk length H of the windows

    def __post_init__(self):
        super().__post_init__()
        if self.horizon < 2:
            raise ValueError(f"horizon must be >= 2, got {self.horizon}")


def main(argv=None) -> int:
    args = parse_experiment_args(LabelConsistencyArgs, argv, "dt-gym exp label-consistency",
                                 __doc__.split("\n")[0])
    output = ExperimentOutput(args.out, "label_consistency")
    store = output.store({"seed": args.seed, "episodes": args.episodes, "horizon": args.horizon})
    rows = []
    for task in args.tasks:  # one resumable cell per task (both recording modes)
        cell = store.run(task.split("/")[-1],
                         lambda task=task: ({"rows": run([task], args.episodes, args.seed, args.horizon)}, None))
        if cell is not None:
            rows += cell["rows"]
    output.write({"args": args.to_dict(), "rows": rows}, to_markdown(rows))
    print(to_markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-consistency"))
