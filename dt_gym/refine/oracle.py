"""The ``oracle`` selection baseline: score candidates by *true* simulator rollouts from a saved state.

This is the upper bound on what a perfect trajectory world model could give the refiner. It needs an env that
can save and restore its full state, step physics without rendering and report its base pose; dt_gym's PyBullet
and ManiSkill envs provide ``save_state()``, ``restore_state(state)``, ``step_physics(action) -> info`` and
``base_pose()`` on the unwrapped env. Each candidate costs ``H`` physics steps, so the oracle is for evaluation,
not deployment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from dt_gym.geometry import base_to_world, to_chunk_local

__all__ = ["SimulatorOracle", "bind_oracle", "OracleFn"]

REQUIRED = ("save_state", "restore_state", "step_physics", "base_pose")
OracleFn = Callable[[int, np.ndarray], np.ndarray]  # (env index, candidates (N, H, A)) -> (N, H, 7) in B_t


class SimulatorOracle:
    """True EE trajectories in ``B_t`` of candidate chunks, by replaying each from the env's current state."""

    def __init__(self, env):
        self.base = env.unwrapped
        missing = [m for m in REQUIRED if not hasattr(self.base, m)]
        if missing:
            raise TypeError(f"the oracle selection needs an env with {missing} on env.unwrapped "
                            f"({type(self.base).__name__} lacks them)")

    def rollout(self, candidates: np.ndarray, anchor: np.ndarray | None = None) -> np.ndarray:
        """``(N, H, A)`` candidates -> ``(N, H, 7)`` executed trajectories in ``B_t``.

        ``anchor`` is the ``(3,)`` base pose ``B_t``; by default the env's current ``base_pose()`` (the anchor
        of a chunk that starts now). Waypoint ``h`` is the pose after action ``h`` (the one-step offset). A
        candidate whose episode ends early (e.g. a collision terminates it) repeats its last pose. The env is
        restored afterwards.
        """
        candidates = np.asarray(candidates)
        N, H, _ = candidates.shape
        out = np.empty((N, H, 7))
        anchor = np.asarray(self.base.base_pose() if anchor is None else anchor, np.float64)
        state = self.base.save_state()
        try:
            for n in range(N):
                self.base.restore_state(state)
                ee, bp = [], []
                for h in range(H):
                    info = self.base.step_physics(candidates[n, h])
                    ee.append(np.asarray(info["ee_pose_base"], np.float64))
                    bp.append(np.asarray(info["base_pose"], np.float64))
                out[n] = to_chunk_local(base_to_world(np.stack(ee), np.stack(bp)), anchor)
        finally:
            self.base.restore_state(state)
        return out


def bind_oracle(oracle) -> OracleFn | None:
    """Normalize the ways to give a policy or wrapper an oracle into one callable ``(env index, (N, H, A)) ->
    (N, H, 7)``: ``None``; such a callable; one env or :class:`SimulatorOracle` (env index 0); or a sequence of
    envs / :class:`SimulatorOracle` (one per env index, e.g. a ``SyncVectorEnv``'s ``envs``)."""
    if oracle is None:
        return None
    if isinstance(oracle, SimulatorOracle) or hasattr(oracle, "unwrapped"):
        oracle = [oracle]
    if isinstance(oracle, Sequence):
        oracles = [o if isinstance(o, SimulatorOracle) else SimulatorOracle(o) for o in oracle]

        def rollout(i: int, candidates: np.ndarray) -> np.ndarray:
            if not 0 <= i < len(oracles):
                raise IndexError(f"oracle: no simulator bound for env {i} ({len(oracles)} bound)")
            return oracles[i].rollout(candidates)

        return rollout
    if callable(oracle):
        return oracle
    raise TypeError(f"oracle must be None, a callable (env_index, candidates) -> trajectories, an env, a "
                    f"SimulatorOracle or a sequence of them, got {type(oracle).__name__}")
