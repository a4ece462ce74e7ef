"""The ``oracle`` selection baseline: score candidates by *true* simulator rollouts from a saved state.

This is the upper bound on what a perfect trajectory world model could give the refiner. It needs an env that
can save and restore its full state and step physics without rendering; dt_gym's PyBullet and ManiSkill envs
provide ``save_state()``, ``restore_state(state)`` and ``step_physics(action) -> info`` on the unwrapped env.
Each candidate costs ``H`` physics steps, so the oracle is for evaluation, not deployment.
"""

from __future__ import annotations

import numpy as np

from dt_gym.geometry import base_to_world, to_chunk_local

__all__ = ["SimulatorOracle", "make_oracle"]


class SimulatorOracle:
    """True EE trajectories in ``B_t`` of candidate chunks, by replaying each from the current saved state."""

    def __init__(self, env):
        self.base = env.unwrapped
        missing = [m for m in ("save_state", "restore_state", "step_physics") if not hasattr(self.base, m)]
        if missing:
            raise TypeError(f"the oracle selection needs an env with {missing} on env.unwrapped "
                            f"({type(self.base).__name__} lacks them)")

    def rollout(self, candidates: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        """``(N, H, A)`` candidates and the ``(3,)`` base pose ``B_t`` -> ``(N, H, 7)`` executed trajectories.

        Waypoint ``h`` is the pose after action ``h`` (the one-step offset). A candidate whose episode ends
        early (e.g. a collision terminates it) repeats its last pose. The env is restored afterwards.
        """
        candidates = np.asarray(candidates)
        N, H, _ = candidates.shape
        out = np.empty((N, H, 7))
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


def make_oracle(env) -> SimulatorOracle:
    return SimulatorOracle(env)
