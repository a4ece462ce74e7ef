"""The numpy, single-env gymnasium face of a ManiSkill Fetch env (our synthetic set-table scene or MS-HAB's own
subtask envs), in the project's conventions (``docs/conventions.md``).

ManiSkill returns batched torch tensors in MS-HAB's observation dict; this adapter converts at the border:

* observation ``Dict``: ``head_rgb`` / ``wrist_rgb`` ``(H, W, 3)`` uint8 from ``sensor_data/fetch_head`` and
  ``fetch_hand`` (omitted with ``obs_mode="state"``), ``state`` ``(42,)`` float32 in
  :data:`dt_gym.embodiment.FETCH` ``state_names`` order (qpos 12, qvel 12, tcp pose 7, object pose 7, goal 3,
  is_grasped 1);
* action ``Box(-1, 1, (13,), float32)``: MS-HAB's normalized ``pd_joint_delta_pos``; out-of-range, NaN or
  wrongly shaped actions raise ``ValueError`` (never clipped);
* ``info`` every step: ``ee_pose_base`` (7,) (``tcp_pose_wrt_base``: the ``gripper_link`` pose in the base frame,
  ``(w, x, y, z)`` quaternion), ``base_pose`` (3,) odometry ``(x, y, yaw)`` of ``base_link`` in the scene's world
  frame, ``is_success``, ``task``, MS-HAB's success components (``success``, ``fail``, ``is_grasped``,
  ``ee_rest``, ``robot_rest``, ``is_static``, ``cumulative_force_within_limit``, ...) as Python scalars, and
  ``instruction`` at reset.

The FK baseline rolls the base forward with ``FETCH.body_twist`` (forward velocity + yaw rate, unicycle) and
``dt_gym.geometry.integrate_planar_twist``; ``base_pose`` here is the simulator's ground truth it is compared to.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from dt_gym.embodiment import FETCH
from dt_gym.geometry import pose_to_se2

__all__ = ["FetchGymAdapter", "OBS_MODES", "check_obs_mode", "check_render_mode", "fetch_state_from_obs"]

OBS_MODES = ("rgb", "state")
_STATE_KEYS = (("agent", "qpos", 12), ("agent", "qvel", 12), ("extra", "tcp_pose_wrt_base", 7),
               ("extra", "obj_pose_wrt_base", 7), ("extra", "goal_pos_wrt_base", 3), ("extra", "is_grasped", 1))
_CAMERAS = (("head_rgb", "fetch_head"), ("wrist_rgb", "fetch_hand"))
# Finite bounds of the 42-D state (joint limits / speeds of Fetch, a 20 m scene); only for the Box declaration.
_STATE_BOUND = 100.0


def _views(sensor_data: dict) -> dict[str, np.ndarray]:
    """``{"head_rgb", "wrist_rgb"}``: the first env's ``(H, W, 3)`` uint8 views in ManiSkill's ``sensor_data``."""
    return {key: _np(sensor_data[cam]["rgb"])[0].astype(np.uint8, copy=False) for key, cam in _CAMERAS}


def check_obs_mode(obs_mode: str) -> None:
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")


def check_render_mode(render_mode: str | None) -> None:
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")


def _np(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def fetch_state_from_obs(raw: dict) -> np.ndarray:
    """``(42,)`` float32 state from MS-HAB's batched observation dict (``agent/*``, ``extra/*``; batch of 1)."""
    parts = []
    for group, key, dim in _STATE_KEYS:
        try:
            v = _np(raw[group][key]).reshape(-1).astype(np.float32)
        except KeyError:
            raise KeyError(f"ManiSkill observation has no {group}/{key} (not an MS-HAB-style Fetch env?)") from None
        if v.size != dim:
            raise ValueError(f"ManiSkill observation {group}/{key}: expected {dim} values, got {v.size}")
        parts.append(v)
    return np.concatenate(parts)


class FetchGymAdapter(gym.Env):
    """Single-env numpy gymnasium env around a ManiSkill Fetch env (``num_envs == 1``, CPU sim).

    Args:
        sim_env: the ManiSkill ``BaseEnv`` (unwrapped), created with ``obs_mode="rgb"`` (cameras) or
            ``"state_dict"`` (state only) and ``control_mode="pd_joint_delta_pos"``.
        task: the task name reported in ``info["task"]``.
        instruction: the language instruction.
        obs_mode: ``"rgb"`` or ``"state"`` (must match how ``sim_env`` was made).
        horizon: the subtask horizon (MS-HAB: 200); ``gym.make`` adds the matching ``TimeLimit``.
        expert_factory: ``(adapter, noise, seed) -> ScriptedExpert`` behind :meth:`make_expert`, or ``None``.
        labeller_factory: ``(adapter) -> labeller`` (``label(obs, info) -> action`` at any state, DAgger / DART
            labels): the adapter then has ``make_labeller()``; without one it has no such attribute, so callers that
            look for a state-only labeller (``env_attr(env, "make_labeller")``) see that there is none.
        source: a one-line description of what is simulated (shown by ``repr``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, sim_env, task: str, instruction: str, obs_mode: str = "rgb", horizon: int = 200,
                 expert_factory: Callable | None = None, source: str = "", labeller_factory: Callable | None = None):
        check_obs_mode(obs_mode)
        if getattr(sim_env, "num_envs", 1) != 1:
            raise ValueError(f"FetchGymAdapter needs num_envs=1, got {sim_env.num_envs}")
        act = sim_env.single_action_space
        if act.shape != (FETCH.action_dim,):
            raise ValueError(f"expected Fetch's 13-D pd_joint_delta_pos action space, got {act}")
        self.sim_env = sim_env
        self.embodiment = FETCH
        self.task = task
        self.instruction = instruction
        self.obs_mode = obs_mode
        self.horizon = int(horizon)
        self.render_mode = sim_env.render_mode
        self._expert_factory = expert_factory
        if labeller_factory is not None:
            self.make_labeller = lambda: labeller_factory(self)
        self.source = source
        self.action_space = spaces.Box(-1.0, 1.0, (FETCH.action_dim,), np.float32)
        obs_spaces = {"state": spaces.Box(-_STATE_BOUND, _STATE_BOUND, (FETCH.state_dim,), np.float32)}
        if obs_mode == "rgb":
            for key, cam in _CAMERAS:
                cfg = sim_env._sensor_configs[cam]
                obs_spaces[key] = spaces.Box(0, 255, (cfg.height, cfg.width, 3), np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)
        self._last_info: dict = {}

    # ------------------------------------------------------------------ conversion
    def _observation(self, raw: dict) -> dict:
        obs = {"state": fetch_state_from_obs(raw)}
        if self.obs_mode == "rgb":
            obs.update(_views(raw["sensor_data"]))
        return obs

    def base_pose(self) -> np.ndarray:
        """``(3,)`` odometry ``(x, y, yaw)`` of ``base_link`` in the world frame (ground truth)."""
        return pose_to_se2(_np(self.sim_env.agent.base_link.pose.raw_pose)[0].astype(np.float64))

    def _info(self, raw_info: dict, state: np.ndarray) -> dict:
        info = {}
        for k, v in raw_info.items():
            arr = _np(v).reshape(-1)
            if arr.size == 1:
                info[k] = arr.item()
        for k in ("success", "fail", "is_grasped", "ee_rest", "robot_rest", "is_static",
                  "cumulative_force_within_limit", "articulation_open", "articulation_closed"):
            if k in info:
                info[k] = bool(info[k])
        info["ee_pose_base"] = state[24:31].astype(np.float64)
        info["base_pose"] = self.base_pose()
        info["is_success"] = bool(info.get("success", False))
        info["task"] = self.task
        return info

    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"action must be numeric, got dtype {a.dtype}")
        a = a.astype(np.float32)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a}")
        if np.any(np.abs(a) > 1.0 + 1e-6):
            raise ValueError(f"action outside [-1, 1] (channels {np.flatnonzero(np.abs(a) > 1.0 + 1e-6).tolist()}): "
                             f"{a}; the env never clips")
        return a

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim_env.reset(seed=seed, options=options)
        # re-apply the fresh state: PhysX drops its contact / solver caches, so a seeded episode does not depend on
        # what ran before it (same seed -> bit-identical episode); observe after that
        self.sim_env.set_state_dict(self.sim_env.get_state_dict())
        raw_info = self.sim_env.get_info()
        raw = self.sim_env.get_obs(raw_info)
        obs = self._observation(raw)
        info = self._info(raw_info, obs["state"])
        info["instruction"] = self.instruction
        self._last_info = info
        return obs, info

    def step(self, action):
        a = self._check_action(action)
        raw, reward, terminated, truncated, raw_info = self.sim_env.step(torch.from_numpy(a)[None])
        obs = self._observation(raw)
        info = self._info(raw_info, obs["state"])
        self._last_info = info
        # A horizon-driven `fail` is a time limit (truncation); only the force limit terminates a failed episode.
        terminated = bool(info.get("success", False)) or not bool(info.get("cumulative_force_within_limit", True))
        return obs, float(_np(reward).reshape(-1)[0]), terminated, False, info

    def step_state(self, action) -> tuple[np.ndarray, dict]:
        """A cheap step that renders nothing: ``(state (42,), info)`` (for oracle scoring with the true simulator).

        It advances the simulation exactly like :meth:`step` (same physics, same success bookkeeping) but builds
        only the state part of the observation, so it costs the same in ``"rgb"`` and ``"state"`` mode.
        """
        a = self._check_action(action)
        env = self.sim_env
        env._step_action(torch.from_numpy(a)[None])
        env._elapsed_steps += 1
        raw_info = env.get_info()
        raw = env._get_obs_state_dict(raw_info)
        state = fetch_state_from_obs(raw)
        info = self._info(raw_info, state)
        self._last_info = info
        return state, info

    def step_physics(self, action) -> dict:
        """The cross-backend name of :meth:`step_state` (the refiner's oracle uses it on every dt_gym env):
        the step's ``info``, with the ``(42,)`` state under ``info["state"]``."""
        state, info = self.step_state(action)
        return {**info, "state": state}

    def render(self):
        if self.render_mode is None:
            raise RuntimeError("render_mode is None; make the env with render_mode='rgb_array'")
        img = self.sim_env.render()
        return _np(img)[0].astype(np.uint8)

    def close(self):
        self.sim_env.close()

    # ------------------------------------------------------------------ state save / restore, expert
    def save_state(self) -> dict:
        """A deep copy of the full simulator state (ManiSkill ``get_state_dict``, task bookkeeping included).

        The state is also re-applied at once: PhysX keeps solver / contact caches that a restore resets, so without
        this the run continuing from here would differ (by ~1e-4) from the replays after :meth:`restore_state`;
        with it, every run from this state is bit-identical.
        """
        def clone(x):
            if isinstance(x, dict):
                return {k: clone(v) for k, v in x.items()}
            return x.clone() if isinstance(x, torch.Tensor) else x

        state = {"sim": clone(self.sim_env.get_state_dict()), "last_info": dict(self._last_info)}
        self.restore_state(state)
        return state

    def restore_state(self, state: dict) -> None:
        """Return to a state from :meth:`save_state`; replaying the same actions afterwards is bit-identical."""
        if not isinstance(state, dict) or "sim" not in state:
            raise ValueError("restore_state expects a dict returned by save_state()")
        self.sim_env.set_state_dict(state["sim"])
        self._last_info = dict(state["last_info"])

    #: what a state policy reads beyond ``obs["state"]``: the joint value of the subtask's articulation (drawer
    #: opening in m, fridge door angle in rad). MS-HAB's observation holds the object pose and the handle position in
    #: the base frame, but while the base pulls or pushes the drawer the handle moves *with* the base, so how far the
    #: drawer has gone is in no observed quantity (the base's world pose is not observed either): the cameras have
    #: to see it, and a state policy without it cannot tell when to stop.
    privileged_names: tuple[str, ...] = ("articulation_qpos",)

    def privileged_state(self) -> np.ndarray:
        """``(1,)`` float32: see :attr:`privileged_names`."""
        art = getattr(self.sim_env, "articulation", None)
        if art is None:
            raise NotImplementedError(f"{self.source or type(self.sim_env).__name__} exposes no articulation")
        return _np(art.qpos).reshape(-1)[:1].astype(np.float32)

    def render_views(self) -> dict[str, np.ndarray]:
        """``{"head_rgb", "wrist_rgb"}``: ``(H, W, 3)`` uint8 views of the current state, rendered now, in either obs
        mode (``obs_mode="rgb"`` renders them at every step; rendering is most of a Fetch step's cost, so a
        recorder that wants frames only every few steps makes the env with ``obs_mode="state"`` and calls this)."""
        return _views(self.sim_env._get_obs_sensor_data())

    def make_expert(self, noise=None, seed: int | None = None):
        """The privileged scripted expert for this subtask (``dt_gym.experts.ScriptedExpert``).

        Call after ``reset``: the expert plans from the current episode's scene state.
        """
        if self._expert_factory is None:
            raise NotImplementedError(f"{self.source or type(self.sim_env).__name__} has no scripted expert")
        return self._expert_factory(self, noise, seed)

    def __repr__(self) -> str:
        return f"FetchGymAdapter(task={self.task!r}, obs_mode={self.obs_mode!r}, source={self.source!r})"
