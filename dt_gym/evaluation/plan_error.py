"""How far the executed motion lands from the policy's own plan, per waypoint, in closed loop.

At every replan the trajectory-guided policy plans ``H`` EE poses in ``B_t``; the env then executes ``execute``
actions of the (possibly refined) chunk. :class:`PlanErrorTracker` maps each executed EE pose into that chunk's
``B_t`` and compares it with planned waypoint ``h`` (the pose planned after action ``h``), giving the mean error
and the mean signed offset (plan - executed, the bias) per waypoint over an evaluation.
"""

from __future__ import annotations

import numpy as np

from dt_gym.geometry import base_to_world, to_chunk_local

__all__ = ["PlanErrorTracker"]


class PlanErrorTracker:
    """Accumulates plan-vs-executed position errors (metres) per waypoint index."""

    def __init__(self, horizon: int):
        self.horizon = horizon
        self._sum = np.zeros(horizon)
        self._bias = np.zeros((horizon, 3))
        self._count = np.zeros(horizon, int)
        self._open: dict[int, list] = {}  # env -> [anchor (3,), plan (H, 7), next waypoint]

    def start(self, env: int, anchor, plan) -> None:
        """A new chunk of env ``env``: its ``B_t`` anchor (base pose at the replanning observation) and plan."""
        if plan is None:
            self._open.pop(env, None)
            return
        self._open[env] = [np.asarray(anchor, np.float64), np.asarray(plan, np.float64), 0]

    def stop(self, env: int) -> None:
        self._open.pop(env, None)

    def step(self, env: int, ee_pose_base, base_pose) -> None:
        """One executed action of env ``env``: the EE pose in the current base frame and the base pose after it."""
        entry = self._open.get(env)
        if entry is None or entry[2] >= self.horizon:
            return
        anchor, plan, h = entry
        world = base_to_world(np.asarray(ee_pose_base, np.float64)[None], np.asarray(base_pose, np.float64))
        executed = to_chunk_local(world, anchor)[0, :3]
        offset = plan[h, :3] - executed
        self._sum[h] += float(np.linalg.norm(offset))
        self._bias[h] += offset
        self._count[h] += 1
        entry[2] = h + 1

    def summary(self) -> dict:
        """``{"per_waypoint_mm": [...], "bias_mm": [[x, y, z], ...], "mean_mm", "count"}`` over the waypoints seen."""
        seen = self._count > 0
        if not seen.any():
            return {"per_waypoint_mm": [], "bias_mm": [], "mean_mm": None, "count": 0}
        per = 1e3 * self._sum[seen] / self._count[seen]
        bias = 1e3 * self._bias[seen] / self._count[seen, None]
        return {"per_waypoint_mm": [round(float(x), 2) for x in per],
                "bias_mm": [[round(float(v), 2) for v in b] for b in bias],
                "mean_mm": round(float(1e3 * self._sum.sum() / self._count.sum()), 2), "count": int(self._count.sum())}
