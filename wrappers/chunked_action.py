"""``ChunkedActionWrapper``: the action becomes a chunk ``Box(H, A)``; one step executes its first ``execute``
actions (receding-horizon execution, like Diffusion Policy's multi-step wrapper, with the Gymnasium 5-tuple).

A vector version is not needed: wrap each sub-env (``gym.make_vec(..., wrappers=[...])``) and use
:class:`dt_gym.wrappers.vector.DTRefineWrapper` on top.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from dt_gym.geometry import base_to_world, to_chunk_local

__all__ = ["ChunkedActionWrapper", "BOUND_TOLERANCE"]

BOUND_TOLERANCE = 1e-6  # a chunk may exceed the action bounds by float32 round-off (what the dt_gym envs accept)


def _count(name: str, value) -> int:
    # bool is an int subclass and 8.5 or "16" would fail later with a numpy error: reject them here, by name
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"ChunkedActionWrapper: {name} must be an int, got {type(value).__name__} {value!r}")
    return int(value)


class ChunkedActionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Execute action chunks: ``step(chunk (H, A))`` runs ``chunk[:execute]`` on the inner env.

    The step returns the last observation, the summed reward, the termination flags of the last executed step
    and that step's ``info`` plus ``info["chunk"]``, the per-step records a world model trains on:

    * ``steps`` (int), ``rewards`` ``(n,)``, ``actions`` ``(n, A)``, ``is_success`` ``(n,)``
    * ``ee_pose_base`` ``(n, 7)`` and ``base_pose`` ``(n, 3)`` after each executed action (if the env reports them)
    * ``ee_pose_chunk_local`` ``(n, 7)``: the executed EE poses in ``B_t``, the base frame at the chunk start
      (waypoint ``h`` is the pose after action ``h``: the paper's one-step offset)
    * ``base_pose_start`` ``(3,)``: the anchor ``B_t``

    Execution stops early when the inner env terminates or truncates. The whole chunk (all ``H`` rows, not only
    the executed ones) is checked against the action space before the first action runs, so a bad chunk changes
    nothing; if the inner env raises mid-chunk anyway, the next chunk's anchor is the pose after the last action
    that did run.

    Args:
        env: an env with a 1-D ``Box`` action space.
        horizon: ``H``, the chunk length the policy predicts (16 in the paper).
        execute: actions executed per chunk (``1 <= execute <= horizon``).

    Example:
        >>> import gymnasium as gym, numpy as np, dt_gym
        >>> inner = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
        >>> env = ChunkedActionWrapper(inner, horizon=16, execute=8)
        >>> env.action_space.shape
        (16, 11)
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros((16, 11), np.float32))
        >>> info["chunk"]["steps"], info["chunk"]["ee_pose_chunk_local"].shape
        (8, (8, 7))

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.Env, horizon: int = 16, execute: int = 8):
        gym.utils.RecordConstructorArgs.__init__(self, horizon=horizon, execute=execute)
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise TypeError(f"ChunkedActionWrapper needs a 1-D Box action space, got {space}")
        horizon, execute = _count("horizon", horizon), _count("execute", execute)
        if horizon < 1 or not 1 <= execute <= horizon:
            raise ValueError(f"ChunkedActionWrapper: need horizon >= 1 and 1 <= execute <= horizon, got "
                             f"horizon={horizon}, execute={execute}")
        self.horizon, self.execute = horizon, execute
        self.action_space = gym.spaces.Box(np.tile(space.low, (horizon, 1)), np.tile(space.high, (horizon, 1)),
                                           dtype=space.dtype)
        self._last_info: dict = {}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_info = info
        return obs, info

    def _check(self, chunk) -> np.ndarray:
        try:
            chunk = np.asarray(chunk)
        except ValueError as e:  # ragged nested lists
            raise ValueError(f"ChunkedActionWrapper: chunk must be a numeric array of shape "
                             f"{self.action_space.shape}: {e}") from None
        if chunk.dtype.kind not in "biuf":
            raise TypeError(f"ChunkedActionWrapper: chunk must be a numeric array of shape {self.action_space.shape}, "
                            f"got dtype {chunk.dtype} ({type(chunk.flat[0]).__name__ if chunk.size else 'empty'})")
        if chunk.shape != self.action_space.shape:
            raise ValueError(f"ChunkedActionWrapper: chunk must have shape {self.action_space.shape}, "
                             f"got {chunk.shape}")
        if not np.all(np.isfinite(chunk)):
            rows = sorted({int(r) for r in np.argwhere(~np.isfinite(chunk))[:, 0]})
            raise ValueError(f"ChunkedActionWrapper: chunk contains NaN or inf (rows {rows})")
        low, high = self.action_space.low, self.action_space.high
        out = (chunk < low - BOUND_TOLERANCE) | (chunk > high + BOUND_TOLERANCE)
        if np.any(out):
            r, c = (int(i) for i in np.argwhere(out)[0])
            raise ValueError(f"ChunkedActionWrapper: chunk row {r}, channel {c} is {float(chunk[r, c])}, outside the "
                             f"action space [{float(low[r, c])}, {float(high[r, c])}] (out of bounds: {int(out.sum())} "
                             f"entries); nothing was executed: clip the chunk to env.action_space first")
        return np.clip(chunk, low, high).astype(self.action_space.dtype, copy=False)

    def step(self, chunk):
        chunk = self._check(chunk)
        anchor = self._last_info.get("base_pose")
        rewards, infos = [], []
        terminated = truncated = False
        obs = None
        for i in range(self.execute):
            obs, r, terminated, truncated, info = self.env.step(chunk[i])
            # per step, so an exception in a later step leaves the next chunk's anchor B_t at the true current pose
            self._last_info = info
            rewards.append(float(r))
            infos.append(info)
            if terminated or truncated:
                break
        n = len(infos)
        rec = {"steps": n, "rewards": np.asarray(rewards), "actions": chunk[:n].copy(),
               "is_success": np.asarray([bool(i.get("is_success", False)) for i in infos])}
        if anchor is not None and all("ee_pose_base" in i and "base_pose" in i for i in infos):
            ee = np.stack([np.asarray(i["ee_pose_base"], np.float64) for i in infos])
            base = np.stack([np.asarray(i["base_pose"], np.float64) for i in infos])
            rec.update(ee_pose_base=ee, base_pose=base, base_pose_start=np.asarray(anchor, np.float64),
                       ee_pose_chunk_local=to_chunk_local(base_to_world(ee, base), anchor))
        info = dict(infos[-1])
        info["chunk"] = rec
        return obs, float(np.sum(rewards)), terminated, truncated, info
