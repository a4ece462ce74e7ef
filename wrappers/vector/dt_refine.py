"""Vector twin of :class:`dt_gym.wrappers.DTRefineWrapper`: one batched world-model call for all sub-envs."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from dt_gym.env_attrs import env_attr
from dt_gym.refine import RefinerConfig
from dt_gym.refine.sampler import CallableSampler
from dt_gym.wrappers.dt_refine import TRAJ_BOUND, parse_action, setup_refinement

__all__ = ["DTRefineWrapper"]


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
        >>> from dt_gym.models.world_models.fk import AnalyticalFKModel
        >>> from dt_gym.embodiment import ARX_LIFT
        >>> from dt_gym.refine import RefinerConfig
        >>> venv = gym.vector.SyncVectorEnv([lambda: ChunkedActionWrapper(
        ...     gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)] * 2)
        >>> wm = AnalyticalFKModel(embodiment=ARX_LIFT)
        >>> venv = DTRefineWrapper(venv, wm, planner="fk", config=RefinerConfig.without_sampler(num_candidates=4))
        >>> obs, info = venv.reset(seed=0)
        >>> obs, rew, term, trunc, info = venv.step(np.zeros((2, 16, 11), np.float32))
        >>> info["dt_refine"]["index"].shape, info["dt_refine"]["scores"].shape
        ((2,), (2, 4))

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.vector.VectorEnv, world_model=None, planner=None,
                 config: RefinerConfig | None = None, obs_adapter: Callable[[dict], dict] | None = None,
                 device: str | torch.device | None = None, sampler: Callable[[dict, int], np.ndarray] | None = None,
                 reference: Callable[[dict], np.ndarray] | None = None):
        super().__init__(env)
        space = env.single_action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 2:
            raise ValueError(f"vector DTRefineWrapper needs sub-envs with a Box(H, A) action space (wrap them with "
                             f"ChunkedActionWrapper), got {space}")
        # an AsyncVectorEnv has no sub-env here: check from the spaces (and the embodiment when we can see it)
        probe = env.envs[0] if hasattr(env, "envs") else None
        oracle = None
        if config is not None and config.predictor == "oracle":  # the default config predicts by world model
            if probe is None:
                raise ValueError("selection='oracle' needs a SyncVectorEnv (candidates are replayed in each sub-env)")
            oracle = list(env.envs)
        setup_refinement(self, "vector DTRefineWrapper", space, env_attr(probe, "embodiment") if probe else None,
                         env.single_observation_space, world_model, planner, config, obs_adapter, device, sampler,
                         oracle, reference)
        if self.planner is None:
            n = env.num_envs
            self.single_action_space = gym.spaces.Dict({
                "actions": space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (self.horizon, 7), np.float32)})
            self.action_space = gym.spaces.Dict({
                "actions": env.action_space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (n, self.horizon, 7), np.float32)})
        self._obs = None
        self._diag: dict = {}
        self._last_chunks: torch.Tensor | None = None  # (n, H, A) the refined chunks sent to the sub-envs

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = obs
        if isinstance(seed, (list, tuple)) and all(isinstance(s, int) for s in seed):
            self.context.reset(list(range(len(seed))), seed=list(seed))  # sub-env i's episode has seed[i]
        else:
            self.context.reset(seed=seed if isinstance(seed, int) else None)  # sub-env i: seed + i (gymnasium's rule)
        if isinstance(seed, int):
            self.refiner.reset(seed)
        return obs, info

    def actions(self, actions):
        if self._obs is None:
            raise RuntimeError("vector DTRefineWrapper: call reset() before step()")
        n = self.env.num_envs
        chunk, plan = parse_action(actions, (n, self.horizon, self.action_dim), "vector DTRefineWrapper")
        obs = self.obs_adapter(self._obs) if self.obs_adapter is not None else self._obs
        obs_b = self.context.model_observation(obs, batched=True)
        chunk_t = torch.as_tensor(chunk, dtype=torch.float32, device=self.refiner.device)
        if plan is None and self.config.predictor != "none":
            if self.planner is None:
                raise ValueError("vector DTRefineWrapper: Box actions without planned trajectories and no planner")
            plan = self.planner(obs_b, chunk_t)
        plan_t = None if plan is None else torch.as_tensor(np.asarray(plan) if not torch.is_tensor(plan) else plan,
                                                           dtype=torch.float32)
        sampler = None
        if self.sampler is not None:
            rows = [{k: v[i] for k, v in self._obs.items()} for i in range(n)]
            sampler = CallableSampler(self.sampler, rows, self.refiner.device)
        res = self.context.refine(obs_b, chunk_t, plan_t, range(n), sampler)
        self.context.advance(range(n))
        self._diag = res.diagnostics(plan=plan_t, proposal=chunk_t)
        self._last_chunks = res.actions
        return res.actions.cpu().numpy().astype(self.env.single_action_space.dtype)

    def step(self, actions):
        obs, rew, term, trunc, info = self.env.step(self.actions(actions))
        info = dict(info)
        info["dt_refine"] = self._diag
        self._obs = obs
        chunk_info = info.get("chunk")
        if isinstance(chunk_info, dict) and "actions" in chunk_info:
            # per-env executed actions (object array of (n_i, A)); keep each env's last one for the smoothness join;
            # an env that just ended is reset on the next step (autoreset): its next chunk has no predecessor
            acts = list(chunk_info["actions"])
            has = np.array([a is not None and len(a) > 0 for a in acts])
            last = np.stack([np.asarray(a)[-1] if h else np.zeros(self.action_dim) for a, h in zip(acts, has)])
            going_on = has & ~np.logical_or(term, trunc)
            self.context.record_executed(range(len(acts)), last, valid=going_on)
            steps = [len(a) if h else 0 for a, h in zip(acts, has)]
            self.context.record_chunk(range(len(acts)), self._last_chunks, steps, valid=going_on)
            ended = np.flatnonzero(np.logical_or(term, trunc))
            if ended.size:  # autoreset starts new episodes there: new random streams (derived seeds)
                self.context.reset(ended.tolist())
        return obs, rew, term, trunc, info
