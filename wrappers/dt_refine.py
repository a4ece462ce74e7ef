"""``DTRefineWrapper``: refine every incoming action chunk with a trajectory world model before it runs.

A vector version exists: :class:`dt_gym.wrappers.vector.DTRefineWrapper` (one batched world-model call for all
sub-envs).
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from dt_gym.embodiment import DEFAULT_IMAGE_KEYS
from dt_gym.env_attrs import env_attr
from dt_gym.refine import RefinerConfig, TrajectoryRefiner
from dt_gym.refine.context import RefinementContext
from dt_gym.refine.refiner import attach_reference, unbatch_diagnostics
from dt_gym.refine.sampler import CallableSampler

__all__ = ["DTRefineWrapper", "resolve_planner", "check_world_model_fits", "model_image_keys", "parse_action",
           "setup_refinement"]

TRAJ_BOUND = 50.0  # metres: finite bounds for the planned-trajectory Box (quaternion entries stay in [-1, 1])


def resolve_planner(planner, embodiment, horizon: int) -> Callable | None:
    """``None`` | ``"fk"`` | callable ``(obs_batch, actions (B, H, A)) -> (B, H, 7)`` | object with ``predict``.

    ``"fk"`` plans the open-loop kinematic trajectory of the proposed chunk (Pinocchio FK of the integrated
    commands, :class:`dt_gym.models.world_models.fk.AnalyticalFKModel`) for ``embodiment``: for a policy that plans no
    trajectory, the intended motion is what its commands would do on an ideal robot; the world model then
    predicts what really happens.
    """
    if planner is None or callable(planner):
        return planner
    if planner == "fk":
        from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

        if embodiment is None:
            raise ValueError("planner='fk' needs the embodiment: an env whose unwrapped env exposes `embodiment`, "
                             "or a world model with one")
        return AnalyticalFKModel(AnalyticalFKConfig(embodiment=embodiment.name, horizon=horizon), embodiment).predict
    if hasattr(planner, "predict"):
        return planner.predict
    raise TypeError(f"planner must be None, 'fk', a callable or an object with predict(), got {type(planner)}")


def check_world_model_fits(world_model, horizon: int, action_dim: int, env_embodiment=None,
                           observation_space: gym.Space | None = None) -> None:
    """Fail before anything runs if the world model was made for another embodiment, horizon, action width or
    state width (read from the env's ``embodiment`` if it has one, else from its spaces)."""
    if world_model is None:
        return
    emb_wm = getattr(world_model, "embodiment", None)
    if env_embodiment is not None and emb_wm is not None:
        env_embodiment.check_same(emb_wm, what="world model")  # the whole robot: URDF, frames, base model too
    wm_h = getattr(getattr(world_model, "config", None), "horizon", None)
    if wm_h is not None and wm_h != horizon:
        raise ValueError(f"world model predicts horizon {wm_h}, the chunked env uses horizon {horizon}")
    wm_a = getattr(emb_wm, "action_dim", None)
    if wm_a is not None and wm_a != action_dim:
        raise ValueError(f"world model expects {wm_a}-D actions, the env's actions are {action_dim}-D")
    state = observation_space.spaces.get("state") if isinstance(observation_space, gym.spaces.Dict) else None
    wm_s = getattr(emb_wm, "state_dim", None)
    if wm_s is not None and state is not None and state.shape[-1:] != (wm_s,):
        raise ValueError(f"world model expects a {wm_s}-D state, the env's observation 'state' is "
                         f"{state.shape[-1] if state.shape else 'scalar'}-D")


def model_image_keys(world_model, env_embodiment) -> tuple[str, ...]:
    """The camera views refinement reads: the world model's embodiment's, else the env's, else dt_gym's two."""
    for emb in (getattr(world_model, "embodiment", None), env_embodiment):
        if emb is not None:
            return tuple(emb.image_keys)
    return DEFAULT_IMAGE_KEYS


def parse_action(action, shape: tuple[int, ...], what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``(actions, plan | None)`` from a ``Box`` chunk or a ``{"actions", "trajectory"}`` dict; checks the chunk's
    shape and finiteness."""
    if isinstance(action, dict):
        if set(action) != {"actions", "trajectory"}:
            raise ValueError(f"{what}: a Dict action needs keys 'actions' and 'trajectory', got {sorted(action)}")
        actions, plan = np.asarray(action["actions"]), np.asarray(action["trajectory"])
    else:
        actions, plan = np.asarray(action), None
    if actions.shape != shape:
        raise ValueError(f"{what}: actions must be {shape}, got {actions.shape}")
    if not np.issubdtype(actions.dtype, np.number) or not np.all(np.isfinite(actions)):
        raise ValueError(f"{what}: actions must be finite numbers (got dtype {actions.dtype}, NaN or inf)")
    return actions, plan


def setup_refinement(wrapper, what: str, space: gym.spaces.Box, env_emb, observation_space, world_model, planner,
                     config: RefinerConfig | None, obs_adapter, device, sampler, oracle, reference=None) -> None:
    """What both refine wrappers set up alike: the config (dt_gym's default, or its sampler-free twin), the checks
    that the world model fits, the planner, the sampler, the refiner and its per-env context."""
    wrapper.horizon, wrapper.action_dim = space.shape
    wrapper.config = config or RefinerConfig.for_sampler(sampler is not None)
    check_world_model_fits(world_model, wrapper.horizon, wrapper.action_dim, env_emb,
                           None if obs_adapter is not None else observation_space)
    wrapper.world_model = world_model
    wrapper.planner = resolve_planner(planner, env_emb or getattr(world_model, "embodiment", None), wrapper.horizon)
    wrapper.obs_adapter = obs_adapter
    if wrapper.config.needs_sampler and sampler is None:
        raise ValueError(f"{what}: RefinerConfig(source={wrapper.config.source!r}) draws candidates from the policy: "
                         f"pass sampler=fn(obs, n) -> (n, H, A) (n more chunks of your policy)")
    if sampler is not None and not callable(sampler):
        raise TypeError(f"{what}: sampler must be a function (obs, n) -> (n, H, A) chunks, got "
                        f"{type(sampler).__name__}")
    wrapper.sampler = sampler
    if wrapper.config.w_reference > 0 and reference is None:
        raise ValueError(f"{what}: RefinerConfig(w_reference={wrapper.config.w_reference}) scores agreement with a "
                         f"reference policy: pass reference=fn(obs_batch) -> (B, H, A) chunks (e.g. "
                         f"ModularCameraPolicy.from_pretrained(task=...).as_reference())")
    wrapper.refiner = TrajectoryRefiner(world_model, wrapper.config, space.low[0], space.high[0], device=device)
    attach_reference(wrapper.refiner, reference)
    wrapper.context = RefinementContext(wrapper.refiner, model_image_keys(world_model, env_emb), wrapper.action_dim,
                                        oracle=oracle)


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
        config: :class:`dt_gym.refine.RefinerConfig` (source, N, scores, rule, selection); default: dt_gym's
            default (policy samples scored by consensus) when a ``sampler`` is given, else
            ``RefinerConfig.without_sampler()`` (the same scoring over the paper's perturbations).
            ``RefinerConfig.paper()`` is the paper's rule.
        obs_adapter: optional callable mapping the env's observation to the world model's dict (its
            embodiment's camera views and ``state``).
        device: where refinement runs (default: the world model's device).
        sampler: for candidates drawn from the upstream policy itself (``RefinerConfig(source="policy")``):
            ``fn(obs, n) -> (n, H, A)``, ``n`` more chunks for this observation. Any stochastic chunked policy
            plugs in this way; the refiner never needs its class.
        reference: for ``RefinerConfig(w_reference > 0)``: a reference policy ``fn(obs_batch) -> (B, H, A)``
            chunks (the world model's observation batch), the candidates are scored by their closeness to.

    Example:
        >>> import gymnasium as gym, numpy as np, dt_gym
        >>> from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper
        >>> from dt_gym.refine import RefinerConfig
        >>> from dt_gym.models.world_models.fk import AnalyticalFKModel
        >>> from dt_gym.embodiment import ARX_LIFT
        >>> base = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)
        >>> wm = AnalyticalFKModel(embodiment=ARX_LIFT)  # any world model; a trained GRU in practice
        >>> env = DTRefineWrapper(base, wm, planner="fk", config=RefinerConfig.without_sampler(num_candidates=8))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros((16, 11), np.float32))
        >>> info["dt_refine"]["scores"].shape
        (8,)

    Change logs:
        v0.1.0 - Initially added.
    """

    def __init__(self, env: gym.Env, world_model=None, planner=None, config: RefinerConfig | None = None,
                 obs_adapter: Callable[[dict], dict] | None = None, device: str | torch.device | None = None,
                 sampler: Callable[[dict, int], np.ndarray] | None = None,
                 reference: Callable[[dict], np.ndarray] | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, world_model=world_model, planner=planner, config=config,
                                                 obs_adapter=obs_adapter, device=device, sampler=sampler,
                                                 reference=reference, _disable_deepcopy=True)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"DTRefineWrapper needs a Box action space, got {type(space).__name__}")
        if len(space.shape) != 2:
            raise ValueError(f"DTRefineWrapper needs a chunked env with a Box(H, A) action space, got shape "
                             f"{space.shape}; wrap the env with dt_gym.wrappers.ChunkedActionWrapper first")
        oracle = config is not None and config.predictor == "oracle"  # the default config predicts by world model
        setup_refinement(self, "DTRefineWrapper", space, env_attr(env, "embodiment"), env.observation_space,
                         world_model, planner, config, obs_adapter, device, sampler,
                         oracle=env if oracle else None, reference=reference)
        if self.planner is None:
            self.action_space = gym.spaces.Dict({
                "actions": space,
                "trajectory": gym.spaces.Box(-TRAJ_BOUND, TRAJ_BOUND, (self.horizon, 7), np.float32),
            })
        self._obs = None
        self._last_diag: dict = {}
        self._last_chunk: torch.Tensor | None = None  # (1, H, A) the refined chunk sent to the env

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = obs
        self.context.reset(seed=seed)  # the episode's random streams derive from the env's seed
        if seed is not None:
            self.refiner.reset(seed)
        return obs, info

    def action(self, action):
        if self._obs is None:
            raise RuntimeError("DTRefineWrapper: call reset() before step()")
        actions, plan = parse_action(action, (self.horizon, self.action_dim), "DTRefineWrapper")
        obs = self.obs_adapter(self._obs) if self.obs_adapter is not None else self._obs
        obs_b = self.context.model_observation(obs, batched=False)
        actions_b = torch.as_tensor(actions, dtype=torch.float32, device=self.refiner.device)[None]
        if plan is None and self.config.predictor != "none":
            if self.planner is None:
                raise ValueError("DTRefineWrapper: got a Box action without a planned trajectory and no planner; "
                                 "send {'actions', 'trajectory'} or construct the wrapper with planner=...")
            plan = self.planner(obs_b, actions_b)
        plan_b = None if plan is None else torch.as_tensor(np.asarray(plan) if not torch.is_tensor(plan) else plan,
                                                           dtype=torch.float32).reshape(1, -1, 7)
        sampler = None if self.sampler is None else CallableSampler(self.sampler, [self._obs], self.refiner.device)
        res = self.context.refine(obs_b, actions_b, plan_b, [0], sampler)
        self.context.advance([0])
        self._last_diag = unbatch_diagnostics(res.diagnostics(plan=plan_b, proposal=actions_b))
        self._last_chunk = res.actions
        return res.actions[0].cpu().numpy().astype(self.env.action_space.dtype)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        info = dict(info)
        info["dt_refine"] = self._last_diag
        self._obs = obs
        executed = info.get("chunk", {}).get("actions")
        if executed is not None and len(executed):
            going_on = [not (terminated or truncated)]
            self.context.record_executed([0], executed[-1:], valid=going_on)
            self.context.record_chunk([0], self._last_chunk, len(executed), valid=going_on)
        return obs, reward, terminated, truncated, info
