"""Vector twin of :class:`dt_gym.wrappers.DTRefineWrapper`: one batched world-model call for all sub-envs."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.oracle import make_oracle
from dt_gym.wrappers.dt_refine import TRAJ_BOUND, check_world_model_fits, fit_to_model, resolve_planner

__all__ = ["DTRefineWrapper"]


def _stack(x) -> np.ndarray:
    """Vector-env infos hold per-env arrays in object arrays; stack them into one float array."""
    return np.stack([np.asarray(v, dtype=np.float64) for v in x])


class DTRefineWrapper(gym.vector.VectorActionWrapper):
    """Refine the chunks of every sub-env of a vector env of chunked envs in one batched call.

    Same semantics as the single-env :class:`dt_gym.wrappers.DTRefineWrapper`: actions are ``(n, H, A)`` chunks
    (with ``planner``) or ``{"actions": (n, H, A), "trajectory": (n, H, 7)}``; ``infos["dt_refine"]`` holds the
    chosen index ``(n,)``, scores ``(n, N)`` and the world model's predictions ``(n, N, H, 7)``. The
    ``oracle`` selection needs a ``SyncVectorEnv`` (it replays candidates inside each sub-env).

    Example:
        >>> import gymnasium as gym, numpy as np, dt_gym
        >>> from dt_gym.wrappers import ChunkedActionWrapper
        >>> from dt_gym.wrappers.vector import DTRefineWrapper
        >>> from dt_gym.models.fk import AnalyticalFKModel
        >>> from dt_gym.embodiment import ARX_LIFT
        >>> from dt_gym.refine import RefinerConfig
        >>> venv = gym.vector.SyncVectorEnv([lambda: ChunkedActionWrapper(
        ...     gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)] * 2)
        >>> wm = AnalyticalFKModel(embodiment=ARX_LIFT)
        >>> venv = DTRefineWrapper(venv, wm, planner="fk", config=RefinerConfig(num_candidates=4))
        >>> obs, info = venv.reset(seed=0)
        >>> obs, rew, term, trunc, info = venv.step(np.zeros((2, 16, 11), np.float32))
        >>> info["dt_refine"]["index"].shape, info["dt_refine"]["scores"].shape
        ((2,), (2, 4))

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.vector.VectorEnv, world_model=None, planner=None,
                 config: RefinerConfig | None = None, obs_adapter: Callable[[dict], dict] | None = None):
        super().__init__(env)
        space = env.single_action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 2:
            raise ValueError(f"vector DTRefineWrapper needs sub-envs with a Box(H, A) action space (wrap them with "
                             f"ChunkedActionWrapper), got {space}")
        self.horizon, self.action_dim = space.shape
        self.config = config or RefinerConfig()
        probe = env.envs[0] if hasattr(env, "envs") else None
        if probe is not None:
            check_world_model_fits(world_model, probe, self.horizon, self.action_dim)
        self.world_model = world_model
        if planner == "fk" and probe is None:
            raise ValueError("planner='fk' on an AsyncVectorEnv: build AnalyticalFKModel(embodiment).predict yourself")
        self.planner = resolve_planner(planner, probe, self.horizon) if probe is not None else planner
        self.obs_adapter = obs_adapter
        self.refiner = TrajectoryRefiner(world_model, self.config, space.low[0], space.high[0])
        self._oracles = None
        if self.config.selection == "oracle":
            if probe is None:
                raise ValueError("selection='oracle' needs a SyncVectorEnv (candidates are replayed in each sub-env)")
            self._oracles = [make_oracle(e) for e in env.envs]
        if self.planner is None:
            n = env.num_envs
            self.single_action_space = gym.spaces.Dict({
                "actions": space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (self.horizon, 7), np.float32)})
            self.action_space = gym.spaces.Dict({
                "actions": env.action_space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (n, self.horizon, 7), np.float32)})
        self._obs = None
        self._base_pose = None
        self._prev = None  # (n, A) last executed action per env
        self._prev_valid = None  # (n,) bool: env has a previous action in its current episode
        self._diag: dict = {}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs, self._prev, self._prev_valid = obs, None, None
        self._base_pose = _stack(info["base_pose"]) if "base_pose" in info else None
        if isinstance(seed, int):
            self.refiner.reset(seed)
        return obs, info

    def actions(self, actions):
        if self._obs is None:
            raise RuntimeError("vector DTRefineWrapper: call reset() before step()")
        n = self.env.num_envs
        if isinstance(actions, dict):
            chunk, plan = np.asarray(actions["actions"]), np.asarray(actions["trajectory"])
        else:
            chunk, plan = np.asarray(actions), None
        if chunk.shape != (n, self.horizon, self.action_dim):
            raise ValueError(f"vector DTRefineWrapper: actions must be {(n, self.horizon, self.action_dim)}, "
                             f"got {chunk.shape}")
        obs = self.obs_adapter(self._obs) if self.obs_adapter is not None else self._obs
        obs_b = fit_to_model({k: torch.as_tensor(np.asarray(obs[k])) for k in ("head_rgb", "wrist_rgb", "state")
                              if k in obs}, self.world_model)
        chunk_t = torch.as_tensor(chunk, dtype=torch.float32)
        if plan is None and self.config.selection in ("world_model", "oracle"):
            if self.planner is None:
                raise ValueError("vector DTRefineWrapper: Box actions without planned trajectories and no planner")
            plan = self.planner(obs_b, chunk_t)
        plan_t = None if plan is None else torch.as_tensor(np.asarray(plan), dtype=torch.float32)
        prev = None if self._prev is None else torch.as_tensor(self._prev, dtype=torch.float32)
        valid = None if self._prev_valid is None else torch.as_tensor(self._prev_valid)
        oracle = None
        if self._oracles is not None:
            def oracle(cand):
                return torch.as_tensor(np.stack([o.rollout(c.numpy(), bp) for o, c, bp in
                                                 zip(self._oracles, cand, self._base_pose)]))
        res = self.refiner.refine(obs_b, chunk_t, plan_t, prev_action=prev, prev_valid=valid, oracle=oracle)
        self._diag = {
            "index": res.index.numpy(), "timing_ms": res.timing_ms,
            "scores": None if res.scores is None else res.scores.numpy(),
            "predicted": None if res.predicted is None else res.predicted.numpy(),
            "planned": None if plan_t is None else plan_t.numpy(), "proposal": chunk,
        }
        return res.actions.numpy().astype(self.env.single_action_space.dtype)

    def step(self, actions):
        obs, rew, term, trunc, info = self.env.step(self.actions(actions))
        info = dict(info)
        info["dt_refine"] = self._diag
        self._obs = obs
        if "base_pose" in info:
            self._base_pose = _stack(info["base_pose"])
        chunk_info = info.get("chunk")
        if isinstance(chunk_info, dict) and "actions" in chunk_info:
            # per-env executed actions (object array of (n_i, A)); keep each env's last one for the smoothness join
            acts = list(chunk_info["actions"])
            has = np.array([a is not None and len(a) > 0 for a in acts])
            self._prev = np.stack([np.asarray(a)[-1] if h else np.zeros(self.action_dim)
                                   for a, h in zip(acts, has)]).astype(np.float32)
            # an env that just ended is reset on the next step (autoreset): its next chunk has no predecessor
            self._prev_valid = has & ~np.logical_or(term, trunc)
        return obs, rew, term, trunc, info
