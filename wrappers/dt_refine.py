"""``DTRefineWrapper``: refine every incoming action chunk with a trajectory world model before it runs.

A vector version exists: :class:`dt_gym.wrappers.vector.DTRefineWrapper` (one batched world-model call for all
sub-envs).
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from dt_gym.models.encoders import resize_images
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.oracle import make_oracle

__all__ = ["DTRefineWrapper", "batch_observation", "fit_to_model", "resolve_planner", "check_world_model_fits"]

TRAJ_BOUND = 50.0  # metres: finite bounds for the planned-trajectory Box (quaternion entries stay in [-1, 1])


def batch_observation(obs: dict, keys=("head_rgb", "wrist_rgb", "state")) -> dict:
    """Unbatched numpy observation -> ``(1, ...)`` torch tensors (only the keys the models read)."""
    return {k: torch.as_tensor(np.asarray(obs[k]))[None] for k in keys if k in obs}


def fit_to_model(obs_b: dict, world_model) -> dict:
    """Resize camera images to the world model's input resolution (area interpolation) if they differ."""
    size = getattr(getattr(world_model, "config", None), "image_size", None)
    if size is None:
        return obs_b
    return {k: resize_images(v, size) if k in ("head_rgb", "wrist_rgb") else v for k, v in obs_b.items()}


def resolve_planner(planner, env: gym.Env, horizon: int) -> Callable | None:
    """``None`` | ``"fk"`` | callable ``(obs_batch, actions (B, H, A)) -> (B, H, 7)`` | object with ``predict``.

    ``"fk"`` plans the open-loop kinematic trajectory of the proposed chunk (Pinocchio FK of the integrated
    commands, :class:`dt_gym.models.fk.AnalyticalFKModel`): for a policy that plans no trajectory, the intended
    motion is what its commands would do on an ideal robot; the world model then predicts what really happens.
    """
    if planner is None or callable(planner):
        return planner
    if planner == "fk":
        from dt_gym.models.fk import AnalyticalFKConfig, AnalyticalFKModel

        emb = getattr(env.unwrapped, "embodiment", None)
        if emb is None:
            raise ValueError("planner='fk' needs an env whose unwrapped env exposes `embodiment`")
        return AnalyticalFKModel(AnalyticalFKConfig(embodiment=emb.name, horizon=horizon), emb).predict
    if hasattr(planner, "predict"):
        return planner.predict
    raise TypeError(f"planner must be None, 'fk', a callable or an object with predict(), got {type(planner)}")


def check_world_model_fits(world_model, env: gym.Env, horizon: int, action_dim: int) -> None:
    """Fail before anything runs if the world model was made for another action layout or horizon."""
    if world_model is None:
        return
    emb_env = getattr(env.unwrapped, "embodiment", None)
    emb_wm = getattr(world_model, "embodiment", None)
    if emb_env is not None and emb_wm is not None:
        emb_env.check_layout(emb_wm.layout(), what="world model")
    wm_h = getattr(getattr(world_model, "config", None), "horizon", None)
    if wm_h is not None and wm_h != horizon:
        raise ValueError(f"world model predicts horizon {wm_h}, the chunked env uses horizon {horizon}")
    wm_a = getattr(emb_wm, "action_dim", None)
    if wm_a is not None and wm_a != action_dim:
        raise ValueError(f"world model expects {wm_a}-D actions, the env's actions are {action_dim}-D")


class DTRefineWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Refine each chunk against its planned trajectory (paper: search-predict-score) before executing it.

    Wrap a chunked env (:class:`dt_gym.wrappers.ChunkedActionWrapper`). The planned trajectory comes from the
    action itself, a ``Dict`` ``{"actions": (H, A), "trajectory": (H, 7)}`` as the trajectory-guided policy
    produces, or, for an upstream policy that plans no trajectory, from ``planner`` (then the action space stays
    ``Box(H, A)``). The wrapper keeps the latest observation (``reset``/``step``), since
    ``ActionWrapper.action`` never sees it. Diagnostics (scores, chosen index, predicted trajectories, the plan,
    timing) are in ``info["dt_refine"]``.

    Trajectory quaternions within 0.1 of unit norm are normalized; others raise ``ValueError``. Camera images
    are resized to the world model's input resolution when the env renders another one.

    Args:
        env: a chunked env with a ``Box(H, A)`` action space.
        world_model: a trajectory world model (``encode``/``rollout``), e.g. ``TrajectoryWorldModel``;
            may be ``None`` for the original/random/oracle selections.
        planner: ``None``, ``"fk"`` or a callable ``(obs_batch, actions (1, H, A)) -> (1, H, 7)``.
        config: :class:`dt_gym.refine.RefinerConfig` (N, sigma, rho, lambda, eta, selection).
        obs_adapter: optional callable mapping the env's observation to the world model's
            ``{"head_rgb", "wrist_rgb", "state"}`` dict.

    Example:
        >>> import gymnasium as gym, numpy as np, dt_gym
        >>> from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
        >>> from dt_gym.refine import RefinerConfig
        >>> from dt_gym.models.fk import AnalyticalFKModel
        >>> from dt_gym.embodiment import ARX_LIFT
        >>> base = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)
        >>> wm = AnalyticalFKModel(embodiment=ARX_LIFT)  # any world model; a trained GRU in practice
        >>> env = DTRefineWrapper(base, wm, planner="fk", config=RefinerConfig(num_candidates=8))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros((16, 11), np.float32))
        >>> info["dt_refine"]["scores"].shape
        (8,)

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.Env, world_model=None, planner=None, config: RefinerConfig | None = None,
                 obs_adapter: Callable[[dict], dict] | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, world_model=world_model, planner=planner, config=config,
                                                 obs_adapter=obs_adapter, _disable_deepcopy=True)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"DTRefineWrapper needs a Box action space, got {type(space).__name__}")
        if len(space.shape) != 2:
            raise ValueError(f"DTRefineWrapper needs a chunked env with a Box(H, A) action space, got shape "
                             f"{space.shape}; wrap the env with dt_gym.wrappers.ChunkedActionWrapper first")
        self.horizon, self.action_dim = space.shape
        self.config = config or RefinerConfig()
        check_world_model_fits(world_model, env, self.horizon, self.action_dim)
        self.world_model = world_model
        self.planner = resolve_planner(planner, env, self.horizon)
        self.obs_adapter = obs_adapter
        self.refiner = TrajectoryRefiner(world_model, self.config, space.low[0], space.high[0])
        self._oracle = make_oracle(env) if self.config.selection == "oracle" else None
        if self.planner is None:
            self.action_space = gym.spaces.Dict({
                "actions": space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (self.horizon, 7), np.float32),
            })
        self._obs, self._info = None, {}
        self._prev_action = None
        self._last_diag: dict = {}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs, self._info, self._prev_action = obs, info, None
        if seed is not None:
            self.refiner.reset(seed)
        return obs, info

    def _model_obs(self) -> dict:
        obs = self.obs_adapter(self._obs) if self.obs_adapter is not None else self._obs
        return fit_to_model(batch_observation(obs), self.world_model)

    def action(self, action):
        if self._obs is None:
            raise RuntimeError("DTRefineWrapper: call reset() before step()")
        if isinstance(action, dict):
            if set(action) != {"actions", "trajectory"}:
                raise ValueError(f"DTRefineWrapper: a Dict action needs keys 'actions' and 'trajectory', got "
                                 f"{sorted(action)}")
            actions, plan = np.asarray(action["actions"]), np.asarray(action["trajectory"])
        else:
            actions, plan = np.asarray(action), None
        if actions.shape != (self.horizon, self.action_dim):
            raise ValueError(f"DTRefineWrapper: actions must be {(self.horizon, self.action_dim)}, got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("DTRefineWrapper: actions contain NaN or inf")
        obs_b = self._model_obs()
        actions_b = torch.as_tensor(actions, dtype=torch.float32)[None]
        if plan is None and self.config.selection in ("world_model", "oracle"):
            if self.planner is None:
                raise ValueError("DTRefineWrapper: got a Box action without a planned trajectory and no planner; "
                                 "send {'actions', 'trajectory'} or construct the wrapper with planner=...")
            plan = self.planner(obs_b, actions_b)
        plan_b = None if plan is None else torch.as_tensor(np.asarray(plan), dtype=torch.float32).reshape(1, -1, 7)
        prev = None if self._prev_action is None else torch.as_tensor(self._prev_action, dtype=torch.float32)[None]
        oracle = None
        if self._oracle is not None:
            anchor = np.asarray(self._info["base_pose"])
            oracle = lambda cand: torch.as_tensor(self._oracle.rollout(cand[0].numpy(), anchor))[None]  # noqa: E731
        res = self.refiner.refine(obs_b, actions_b, plan_b, prev_action=prev, oracle=oracle)
        self._last_diag = res.diagnostics(0)
        self._last_diag["planned"] = None if plan_b is None else plan_b[0].numpy()
        self._last_diag["proposal"] = actions
        return res.actions[0].numpy().astype(self.env.action_space.dtype)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        info = dict(info)
        info["dt_refine"] = self._last_diag
        self._obs, self._info = obs, info
        executed = info.get("chunk", {}).get("actions")
        self._prev_action = None if executed is None or len(executed) == 0 else np.asarray(executed[-1])
        return obs, reward, terminated, truncated, info
