"""``ArxLiftEnv``: the ARX LIFT analogue robot joined with one task, as a Gymnasium env.

Spaces (``dt_gym.embodiment.ARX_LIFT``, docs/conventions.md):

* action ``Box(-1, 1, (11,), float32)``: ``[vx, vy, wz, d_lift, dq1..dq6, grip]``, denormalized with
  ``ARX_LIFT.denormalize`` (0.2 m/s, 0.2 m/s, 0.45 rad/s, 0.01 m/step, 0.12 rad/step; grip -1 closed .. +1
  open, total finger opening ``0.044 + 0.044 * a`` m). One action per 0.1 s over 24 physics steps at 240 Hz.
* observation ``Dict``: ``head_rgb``, ``wrist_rgb`` ``(S, S, 3)`` uint8 (omitted with ``obs_mode="state"``) and
  ``state`` ``(25,)`` float32 in ``ARX_LIFT.state_names`` order (base twist from the odometry filter, EE pose in
  the base frame).

``info`` every step: ``ee_pose_base`` ``(7,)`` (base frame), ``base_pose`` ``(3,)`` odometry estimate
``(x, y, yaw)``, ``base_pose_true`` ``(3,)`` (ground truth), ``base_pose_measured`` ``(3,)`` (the raw noisy
measurement the filter fused), ``is_success``, ``task``, ``grasped``, ``robot_collision``, plus
``fruit`` (pick-and-place) or ``drawer_opening`` (drawer tasks); ``instruction`` at reset.

Example:
    >>> import gymnasium as gym, dt_gym
    >>> env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state")
    >>> obs, info = env.reset(seed=0)
    >>> obs["state"].shape, info["instruction"]
    ((25,), 'open the drawer')
"""

from __future__ import annotations

import weakref

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dt_gym.embodiment import ARX_LIFT
from dt_gym.envs.pybullet.client import SimClient, Snapshot
from dt_gym.envs.pybullet.objects import add_floor
from dt_gym.envs.pybullet.robot import ArxLiftRobot, RealismConfig
from dt_gym.envs.pybullet.tasks import TASKS, Task, make_task
from dt_gym.envs.pybullet.urdf_builder import ARM_LIMITS, FINGER_STROKE, LIFT_RANGE
from dt_gym.geometry import wrap_angle

__all__ = ["ArxLiftEnv", "ACTION_TOLERANCE", "PRIVILEGED_NAMES", "validate_action"]

ACTION_TOLERANCE = 1e-6  # normalized actions may exceed [-1, 1] by this much (float32 round-off), not more
# ArxLiftEnv.privileged_state(): task one-hot (TASKS order), then object state in the true base frame
PRIVILEGED_NAMES = ("is_pick_place", "is_open_drawer", "is_close_drawer", "fruit_x", "fruit_y", "fruit_z", "bowl_x",
                    "bowl_y", "bowl_z", "handle_x", "handle_y", "handle_z", "normal_x", "normal_y", "opening")
_VEL_BOUND = 100.0  # rad/s or m/s: far above anything the motors reach; finite so env checkers do not warn


def validate_action(action, dim: int = ARX_LIFT.action_dim) -> np.ndarray:
    """Check a normalized action and return it as float64 ``(dim,)``; bad input raises ``ValueError``.

    Values within :data:`ACTION_TOLERANCE` outside ``[-1, 1]`` are accepted and snapped to the bound.
    """
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"action must be a numeric array of shape ({dim},), got {type(action).__name__}") from e
    if a.shape != (dim,):
        raise ValueError(f"action must have shape ({dim},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = [ARX_LIFT.action_names[i] for i in np.flatnonzero(~np.isfinite(a))]
        raise ValueError(f"action contains NaN or inf in channels {bad}")
    over = np.abs(a) > 1.0 + ACTION_TOLERANCE
    if np.any(over):
        bad = {ARX_LIFT.action_names[i]: float(a[i]) for i in np.flatnonzero(over)}
        raise ValueError(f"action out of bounds [-1, 1] (normalized) in channels {bad}; "
                         "clip or rescale it before env.step")
    return np.clip(a, -1.0, 1.0)


def _state_space() -> spaces.Box:
    margin = 0.2  # soft PD and contacts can push joints slightly past their limits
    lo = [LIFT_RANGE[0] - 0.05] + [l - margin for l, _, _, _ in ARM_LIMITS] + [-0.01] + [-_VEL_BOUND] * 7
    hi = [LIFT_RANGE[1] + 0.05] + [h + margin for _, h, _, _ in ARM_LIMITS] + [2 * FINGER_STROKE + 0.01]
    hi += [_VEL_BOUND] * 7
    lo += [-5.0] * 3 + [-2.0] * 3 + [-1.0] * 4  # base twist, EE position (arm reach < 1.5 m), quaternion
    hi += [5.0] * 3 + [2.0] * 3 + [1.0] * 4
    assert len(lo) == ARX_LIFT.state_dim
    return spaces.Box(np.array(lo, np.float32), np.array(hi, np.float32), dtype=np.float32)


class ArxLiftEnv(gym.Env):
    """ARX LIFT analogue mobile manipulator in PyBullet with a pick-and-place or drawer task.

    Args (all JSON-serialisable):
        task: ``"pick_place"``, ``"open_drawer"`` or ``"close_drawer"``.
        fruit: for ``pick_place``: ``"apple"``, ``"orange"``, ``"pear"``, ``"mangosteen"``, or ``None`` (random
            fruit per episode).
        obs_mode: ``"rgb"`` (both cameras + state) or ``"state"`` (state only: fast, no rendering).
        image_size: camera image side in pixels (square), 96 by default.
        render_mode: ``None`` or ``"rgb_array"`` (third-person view of ``render_size`` pixels).
        render_size: side of the ``render()`` image.
        realism: ``None`` / ``"on"`` (default knobs), ``"off"``, or a dict overriding
            :class:`~dt_gym.envs.pybullet.robot.RealismConfig` fields.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    privileged_names = PRIVILEGED_NAMES  # the entries of privileged_state(), in order

    def __init__(self, task: str = "pick_place", fruit: str | None = None, obs_mode: str = "rgb",
                 image_size: int = 96, render_mode: str | None = None, render_size: int = 256,
                 realism: dict | str | None = None):
        if task not in TASKS:
            raise ValueError(f"ArxLiftEnv: unknown task {task!r}; choose from {sorted(TASKS)}")
        if obs_mode not in ("rgb", "state"):
            raise ValueError(f"ArxLiftEnv: obs_mode must be 'rgb' or 'state', got {obs_mode!r}")
        for name, value in (("image_size", image_size), ("render_size", render_size)):
            if isinstance(value, bool) or not isinstance(value, int) or not 8 <= value <= 1024:
                raise ValueError(f"ArxLiftEnv: {name} must be an int in [8, 1024], got {value!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"ArxLiftEnv: render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.task_name, self.fruit, self.obs_mode = task, fruit, obs_mode
        self.image_size, self.render_size, self.render_mode = image_size, render_size, render_mode
        self.realism = RealismConfig.from_kwarg(realism)
        if fruit is not None and task != "pick_place":
            raise ValueError(f"ArxLiftEnv: fruit={fruit!r} only applies to task 'pick_place'")
        self.embodiment = ARX_LIFT
        self.action_space = spaces.Box(-1.0, 1.0, (ARX_LIFT.action_dim,), np.float32)
        obs = {"state": _state_space()}
        if obs_mode == "rgb":
            img = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
            obs = {"head_rgb": img, "wrist_rgb": img, **obs}
        self.observation_space = spaces.Dict(obs)
        self.sim: SimClient | None = None
        self.robot: ArxLiftRobot | None = None
        self.task: Task | None = None
        self.elapsed_steps = 0
        self._noise_rng = np.random.default_rng(0)
        self._build(np.random.default_rng(0))  # a valid world before the first reset, so render() and spaces work

    # ------------------------------------------------------------------ world construction
    def _build(self, rng: np.random.Generator) -> None:
        if self.sim is None:
            self.sim = SimClient(timestep=ARX_LIFT.control_dt / ARX_LIFT.base_substeps)
            # an env dropped without close() disconnects its physics server when it is freed (nothing in the env
            # refers back to it, so refcounting frees it at once; see SimClient.register_state)
            self._closer = weakref.finalize(self, self.sim.close)
        else:
            self.sim.reset_world()  # reusing the server keeps reset cheap; a fresh world is fully deterministic
        sim = self.sim
        add_floor(sim)
        self.robot = ArxLiftRobot(sim, self.realism, ARX_LIFT.base_substeps)
        self.task = make_task(self.task_name, sim, self.robot, self.realism, self.fruit)
        base, lift, arm = self.task.build(rng)
        # Noise (slip, odometry) gets its own stream, so the layout does not depend on how noise is drawn.
        self._noise_rng = np.random.default_rng(int(rng.integers(2**63)))
        self.robot.reset(base, lift, arm, FINGER_STROKE, rng=self._noise_rng)
        self.robot.hold(self.task.settle_steps)
        sim.register_state("env", self._get_env_state, self._set_env_state)
        self.elapsed_steps = 0

    @property
    def instruction(self) -> str:
        """The episode's language instruction (e.g. ``"put the apple in the bowl"``)."""
        return self.task.instruction

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"ArxLiftEnv.reset: no options are supported, got {sorted(options)}")
        self._build(self.np_random)
        info = self._info()
        info["instruction"] = self.instruction
        return self._obs(), info

    def step(self, action):
        info = self.step_physics(action)
        reward = 1.0 if info["is_success"] else 0.0
        return self._obs(), reward, bool(info["is_success"]), False, info

    def step_physics(self, action) -> dict:
        """Advance one control step without rendering; returns the step's ``info`` (``info["state"]`` holds the
        ``(25,)`` float32 state). For search and oracle rollouts that only need poses."""
        self._require_open()
        a = validate_action(action)
        self.robot.apply(ARX_LIFT.denormalize(a), self._noise_rng)
        self.elapsed_steps += 1
        info = self._info()
        info["state"] = self.robot.proprio().astype(np.float32)
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("ArxLiftEnv.render() called without render_mode; make the env with "
                            "render_mode='rgb_array'")
            return None
        self._require_open()
        focus = np.array([0.75, 0.0, 0.55])
        return self.sim.render_orbit(focus, distance=2.3, yaw_deg=-55.0, pitch_deg=-32.0,
                                     width=self.render_size, height=self.render_size)

    def close(self):
        if self.sim is not None:
            self._closer()  # sim.close(), once
            self.sim = None

    # ------------------------------------------------------------------ observations
    def _obs(self) -> dict:
        obs = {"state": self.robot.proprio().astype(np.float32)}
        if self.obs_mode == "rgb":
            obs = {"head_rgb": self.robot.head_image(self.image_size),
                   "wrist_rgb": self.robot.wrist_image(self.image_size), **obs}
        return obs

    def _info(self) -> dict:
        true = self.robot.base_pose_true()
        true[2] = wrap_angle(true[2])
        measured = self.robot.base_pose_measured.copy()
        measured[2] = wrap_angle(measured[2])
        return {
            "ee_pose_base": self.robot.ee_pose_base(),
            "base_pose": self.robot.base_pose_estimate,
            "base_pose_true": true,
            "base_pose_measured": measured,
            "is_success": bool(self.task.is_success()),
            "task": self.task.name,
            **self.task.info(),
        }

    # ------------------------------------------------------------------ snapshots and experts
    def observation(self) -> dict:
        """The observation of the current state, as ``reset`` / ``step`` return it (e.g. after ``restore_state``)."""
        self._require_open()
        return self._obs()

    def base_pose(self) -> np.ndarray:
        """``(3,)`` odometry estimate ``(x, y, yaw)`` of the current state (what ``info["base_pose"]`` reports):
        the anchor ``B_t`` of a chunk started now."""
        self._require_open()
        return np.array(self.robot.base_pose_estimate, dtype=np.float64)

    def privileged_state(self) -> np.ndarray:
        """``(15,)`` float32 object state in the *true* base frame, in :data:`PRIVILEGED_NAMES` order: the task
        one-hot, then the fruit and bowl positions (pick-and-place), the handle position, the drawer's outward
        direction (xy) and its opening (drawers); zeros where a task has no such object. Positions are rotated
        into the base heading around the base position, z stays the height above the floor.

        Privileged: no camera gives it. It feeds the state-only ceiling policy (``dt-gym exp state-ceiling``),
        which asks what behaviour cloning learns from the demos when perception is perfect."""
        self._require_open()
        x, y, yaw = self.robot.base_pose_true()
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> base heading
        origin = np.array([x, y, 0.0])
        pts = self.task.privileged_points()
        out = np.zeros(len(PRIVILEGED_NAMES), np.float32)
        out[list(TASKS).index(self.task.name)] = 1.0
        for key, at in (("fruit", 3), ("bowl", 6), ("handle", 9)):
            if key in pts:
                out[at:at + 3] = rot @ (np.asarray(pts[key], float) - origin)
        if "normal" in pts:
            out[12:14] = (rot @ np.asarray(pts["normal"], float))[:2]
            out[14] = float(pts["opening"][0])
        return out

    def save_state(self) -> Snapshot:
        """Snapshot of physics, controller targets, odometry filter, noise RNG and step count (this episode)."""
        self._require_open()
        return self.sim.save_state()

    def restore_state(self, snapshot: Snapshot) -> None:
        """Return to a snapshot from :meth:`save_state` of the current episode; replays are bit-identical."""
        self._require_open()
        self.sim.restore_state(snapshot)

    def reseed_noise(self, seed: int) -> None:
        """Draw the realism noise (wheel slip, odometry drift, joint noise) from ``seed`` from now on: runs that
        continue from one restored snapshot then differ in their noise as independent episodes would, instead
        of replaying the snapshot's stream (candidate labelling continues each candidate several times)."""
        self._require_open()
        self._noise_rng = np.random.default_rng(int(seed))

    def _get_env_state(self) -> dict:
        return {"noise_rng": self._noise_rng.bit_generator.state, "elapsed_steps": self.elapsed_steps}

    def _set_env_state(self, state: dict) -> None:
        self._noise_rng.bit_generator.state = state["noise_rng"]
        self.elapsed_steps = int(state["elapsed_steps"])

    def make_expert(self, noise=None, seed: int | None = None):
        """The privileged scripted expert of this env's task (see :mod:`dt_gym.envs.pybullet.experts`).

        Args:
            noise: a :class:`dt_gym.experts.ExpertNoise` (``None``: clean expert).
            seed: seed of the expert's own noise (``None``: nondeterministic noise).
        """
        from dt_gym.envs.pybullet.experts import make_expert

        return make_expert(self, noise=noise, seed=seed)

    def make_labeller(self):
        """The expert's state-only labeller (:mod:`dt_gym.envs.pybullet.expert_labels`): ``label()`` is the clean
        expert's action at the current state, whatever led there (DAgger); raises ``LabelUnavailable``."""
        from dt_gym.envs.pybullet.expert_labels import make_labeller

        return make_labeller(self)

    def _require_open(self) -> None:
        if self.sim is None:
            raise RuntimeError("ArxLiftEnv is closed")
