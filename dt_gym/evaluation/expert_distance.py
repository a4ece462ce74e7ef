"""The cheap same-state label a scripted expert gives: how far each candidate chunk is from the expert's own chunk.

RoboMonkey-style scorers rank a state's candidate chunks by their distance to a reference; here the reference is
the env's state-only expert (``env.unwrapped.make_labeller()``, :mod:`dt_gym.experiments.relabel`), simulated
``H`` steps from the decision's state and undone. Two distances, both ``(N,)`` scores where higher is closer:

* ``expert_action``: minus the mean squared difference of the standardized actions (the world model's action
  normalizer) over the expert's steps;
* ``expert_trajectory``: minus :func:`dt_gym.refine.score.trajectory_distance` between each candidate's
  *predicted* EE trajectory (``B_t``, the world model's) and the expert's EE trajectory in ``B_t``.

Only decisions at ``t = 0`` are re-created (``env.reset(seed)`` is the decision's state, checked against the
stored observation's ``state`` bit for bit); a later decision would need the policy's whole prefix replayed.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["reference_env", "expert_reference", "reference_here", "expert_distance_scores"]


def reference_env(task: str):
    """A state-only env of ``task`` to re-create decisions in (make it once; no cameras: the expert reads state)."""
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    return gym.make(task, obs_mode="state")


def reference_here(env, base_pose, horizon: int) -> dict[str, np.ndarray]:
    """The expert's chunk from ``env``'s current state, simulated and undone (``env`` is left where it was):
    ``{"actions" (h, A), "trajectory" (h, 7) in B_t}``; ``base_pose`` ``(3,)``: the base at this state."""
    from dt_gym.experiments.relabel import expert_chunk, make_labeller
    from dt_gym.geometry import base_to_world, to_chunk_local

    actions, ee, base = expert_chunk(env, make_labeller(env), horizon)
    traj = to_chunk_local(base_to_world(ee, base), np.asarray(base_pose, np.float64))
    return {"actions": actions.astype(np.float32), "trajectory": traj.astype(np.float32)}


def expert_reference(env, seed: int, state: np.ndarray, horizon: int) -> dict[str, np.ndarray]:
    """:func:`reference_here` at the reset state of episode ``seed`` (``env``: a :func:`reference_env`, reused
    across decisions, or a task id to make one for this call). Raises ``ValueError`` if the reset state is not the
    stored decision's ``state`` (the labels came from another env version or a later step)."""
    own = isinstance(env, str)
    task = env if own else env.spec.id
    env = reference_env(env) if own else env
    try:
        obs, info = env.unwrapped.reset(seed=int(seed))
        now = np.asarray(obs["state"], np.float32)
        if not np.array_equal(now, np.asarray(state, np.float32)):
            raise ValueError(f"expert_reference: {task} reset with seed {seed} is not the labelled decision's state "
                             f"(max |difference| {float(np.abs(now - state).max()):.3g}): only t = 0 decisions of "
                             f"this env version can be re-created")
        return reference_here(env, info["base_pose"], horizon)
    finally:
        if own:
            env.close()


def expert_distance_scores(candidates: np.ndarray, predicted: np.ndarray, reference: dict[str, np.ndarray],
                           normalizer) -> dict[str, np.ndarray]:
    """``(N, H, A)`` candidates and ``(N, H, 7)`` predicted trajectories of one decision against the expert's
    :func:`expert_reference` -> ``{"expert_action": (N,), "expert_trajectory": (N,)}`` (higher = closer)."""
    from dt_gym.refine.score import trajectory_distance

    h = len(reference["actions"])
    if candidates.ndim != 3 or predicted.shape[:2] != candidates.shape[:2] or h > candidates.shape[1]:
        raise ValueError(f"expert_distance_scores: candidates (N, H, A) {candidates.shape}, predicted (N, H, 7) "
                         f"{predicted.shape} and an expert chunk of {h} <= H steps are needed")
    cand = torch.as_tensor(candidates[:, :h], dtype=torch.float32)
    exp = torch.as_tensor(reference["actions"], dtype=torch.float32)
    c_n = normalizer.normalize("actions", cand)
    e_n = normalizer.normalize("actions", exp[None])
    action = -((c_n - e_n) ** 2).mean((1, 2))
    traj = -trajectory_distance(torch.as_tensor(predicted[:, :h], dtype=torch.float32),
                                torch.as_tensor(reference["trajectory"])[None])
    return {"expert_action": action.numpy(), "expert_trajectory": traj.numpy()}
