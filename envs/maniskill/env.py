"""Our six ``set_table`` subtasks on the synthetic kitchen: a ManiSkill 3 env (batched torch, ``num_envs=1``) that
follows MS-HAB's conventions, and the factory behind the ``dt_gym/FetchSetTable-*-v0`` ids.

MS-HAB conventions reproduced (``shared/notes/mshab.md`` section 4): Fetch with ``pd_joint_delta_pos`` (13-D
normalized action), 100 Hz physics / 20 Hz control, a 200-step horizon, the ``fetch_head`` / ``fetch_hand`` cameras
(128x128), MS-HAB's observation dict (``agent/qpos`` and ``agent/qvel`` without the 3 virtual base joints,
``extra/{tcp_pose_wrt_base, obj_pose_wrt_base, goal_pos_wrt_base, is_grasped}``, i.e. the 42-D state) and its
success rule (:func:`dt_gym.envs.maniskill.tasks.success_components`). It is an MS-HAB-compatible interface on a
synthetic scene: numbers measured here are not MS-HAB results.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs.pose import Pose, vectorize_pose
from mani_skill.utils.structs.types import SimConfig

from dt_gym.envs.maniskill.scene import SetTableLayout, SetTableScene
from dt_gym.envs.maniskill.spawn import EpisodeInit, SpawnConfig, sample_episode
from dt_gym.envs.maniskill.tasks import EE_REST_POS_WRT_BASE, FETCH_REST_QPOS, get_subtask, success_components

__all__ = ["FetchSetTableEnv", "make_fetch_set_table_env"]


class FetchSetTableEnv(BaseEnv):
    """One ``set_table`` subtask with Fetch in the primitive kitchen (ManiSkill API: batched torch tensors).

    Use :func:`make_fetch_set_table_env` (or ``gym.make("dt_gym/FetchSetTable-<Task>-v0")``) for the numpy,
    single-env gymnasium interface; this class is the simulator side.

    Args:
        subtask: one of :data:`dt_gym.envs.maniskill.tasks.SUBTASK_NAMES`.
        layout: scene dimensions (:class:`SetTableLayout`).
        spawn: per-episode randomization ranges (:class:`SpawnConfig`).
        **kwargs: passed to ManiSkill's ``BaseEnv`` (``obs_mode``, ``render_mode``, ``sensor_configs``, ...).
    """

    SUPPORTED_ROBOTS = ["fetch"]
    SUPPORTED_REWARD_MODES = ("sparse", "none")
    agent: object  # mani_skill.agents.robots.Fetch

    def __init__(self, *args, subtask: str = "pick_apple", layout: SetTableLayout | None = None,
                 spawn: SpawnConfig | None = None, robot_uids: str = "fetch", **kwargs):
        self.subtask = get_subtask(subtask)
        self.layout = layout or SetTableLayout()
        self.spawn = spawn or SpawnConfig()
        self.episode_init: EpisodeInit | None = None
        if robot_uids != "fetch":
            raise ValueError(f"FetchSetTableEnv supports robot_uids='fetch' only, got {robot_uids!r}")
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError("FetchSetTableEnv runs one env on the CPU (num_envs=1)")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=100, control_freq=20)  # MS-HAB: 100 Hz physics, 20 Hz control

    @property
    def _default_sensor_configs(self):
        return []  # the cameras are Fetch's own: fetch_head and fetch_hand

    @property
    def _default_human_render_camera_configs(self):
        # a fixed view of the whole workspace from above the robot's side: counter (left), fridge (right)
        L = self.layout
        mid = 0.5 * (L.counter_y + L.fridge_y)
        pose = sapien_utils.look_at([-2.4, mid + 0.9, 2.3], [-0.1, mid - 0.1, 0.7])
        return CameraConfig("render_camera", pose, 384, 384, 1.0, 0.01, 20)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[-2.5, self.layout.counter_y, 0.0]))

    def _load_scene(self, options: dict):
        self.scene_builder = SetTableScene(self, self.layout)
        self.scene_builder.build()
        sb = self.scene_builder
        self.articulation = sb.fridge if self.subtask.articulation == "fridge" else sb.counter
        self.handle_link = self.articulation.links[1]  # the door / drawer link (MS-HAB: articulation_handle_link_idx)
        obj = self.subtask.object_name
        self.target_object = None if obj is None else (sb.apple if obj == "013_apple" else sb.bowl)
        self.ee_rest_wrt_base = Pose.create_from_pq(p=EE_REST_POS_WRT_BASE, device=self.device)
        self._force_links = [link.name for link in self.agent.robot.get_links()
                             if link.name not in ("l_gripper_finger_link", "r_gripper_finger_link")]

    def _after_reconfigure(self, options):
        self.robot_cumulative_force = torch.zeros(self.num_envs, device=self.device)

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        sb, L = self.scene_builder, self.layout
        init = sample_episode(self.subtask, L, self.spawn, self._episode_rng)
        self.episode_init = init
        sb.initialize()
        sb.set_articulation_state(sb.counter, init.drawer)
        sb.set_articulation_state(sb.fridge, init.door)
        sb.apple.set_pose(Pose.create_from_pq(p=init.apple_pos))
        sb.bowl.set_pose(Pose.create_from_pq(p=init.bowl_pos, q=[np.cos(init.bowl_yaw / 2), 0, 0,
                                                                  np.sin(init.bowl_yaw / 2)]))
        qpos = torch.tensor(FETCH_REST_QPOS, dtype=torch.float32, device=self.device)
        self.agent.reset(qpos[None])
        self.agent.robot.set_pose(Pose.create_from_pq(
            p=[init.robot_xy[0], init.robot_xy[1], 0.0],
            q=[np.cos(init.robot_yaw / 2), 0.0, 0.0, np.sin(init.robot_yaw / 2)]))
        self.robot_cumulative_force[env_idx] = 0.0

    # ------------------------------------------------------------------ success / info
    def handle_pos_world(self) -> torch.Tensor:
        """(N, 3) centre of the active handle bar, world frame (MS-HAB's ``handle_world_poses``)."""
        L = self.layout
        if self.subtask.articulation == "kitchen_counter":
            local = [-L.handle_standoff + 0.5 * L.wall, 0.0, L.drawer_handle_closed[2] - L.drawer_z]
        else:
            local = [-(0.5 * L.wall + L.handle_standoff), L.door_radius, L.door_handle_z - L.shelf_z]
        return (self.handle_link.pose * Pose.create_from_pq(p=local, device=self.device)).p

    def evaluate(self) -> dict:
        robot = self.agent.robot
        force = robot.get_net_contact_forces(self._force_links).norm(dim=-1).sum(dim=-1)
        # contacts are those of the last physics step: none has run yet at reset (MS-HAB sums them at reset too)
        force = torch.where(self.elapsed_steps > 0, force, torch.zeros_like(force))
        self.robot_cumulative_force = self.robot_cumulative_force + force
        if self.subtask.kind == "pick":
            grasped = self.agent.is_grasping(self.target_object, max_angle=30)
        else:
            grasped = self.agent.is_grasping(self.handle_link, max_angle=30)
        ee_rest_world = (self.agent.base_link.pose * self.ee_rest_wrt_base).p
        info = success_components(
            self.subtask,
            tcp_pos_world=self.agent.tcp_pose.p,
            ee_rest_world=ee_rest_world,
            robot_qpos=robot.get_qpos(),
            robot_qvel=robot.get_qvel(),
            is_grasped=grasped,
            joint_value=self.articulation.qpos[:, 0],
            joint_limits=self.articulation.qlimits[:, 0],
            cumulative_force=self.robot_cumulative_force,
            elapsed_steps=self.elapsed_steps,
        )
        info["robot_force"] = force
        info["robot_cumulative_force"] = self.robot_cumulative_force.clone()
        info["articulation_qpos"] = self.articulation.qpos[:, 0].clone()
        return info

    def _get_obs_agent(self):
        # MS-HAB drops the 3 virtual base joints (root x, y, yaw) from qpos / qvel
        return {"qpos": self.agent.robot.get_qpos()[..., 3:], "qvel": self.agent.robot.get_qvel()[..., 3:]}

    def _get_obs_extra(self, info: dict):
        base_inv = self.agent.base_link.pose.inv()
        obj = torch.zeros(self.num_envs, 7, device=self.device)
        goal = torch.zeros(self.num_envs, 3, device=self.device)
        if self.target_object is not None:
            obj = vectorize_pose(base_inv * self.target_object.pose)
        if self.subtask.kind != "pick":
            goal = (base_inv * Pose.create_from_pq(p=self.handle_pos_world())).p
        return {
            "tcp_pose_wrt_base": vectorize_pose(base_inv * self.agent.tcp.pose),
            "obj_pose_wrt_base": obj,
            "goal_pos_wrt_base": goal,
            "is_grasped": info["is_grasped"],
        }

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float()

    # ------------------------------------------------------------------ state save / restore
    def get_state_dict(self):
        state = super().get_state_dict()
        state["task"] = {"robot_cumulative_force": self.robot_cumulative_force.clone(),
                         "elapsed_steps": self._elapsed_steps.clone()}
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        super().set_state_dict(state, env_idx)
        task = state.get("task")
        if task is not None:
            self.robot_cumulative_force = task["robot_cumulative_force"].clone()
            self._elapsed_steps = task["elapsed_steps"].clone()


def make_fetch_set_table_env(subtask: str, obs_mode: str = "rgb", image_size: int = 128,
                             render_mode: str | None = None, shader: str = "minimal", layout: dict | None = None,
                             spawn: dict | None = None):
    """The ``dt_gym/FetchSetTable-<Task>-v0`` entry point: our synthetic scene behind the numpy adapter.

    Args:
        subtask: ``"pick_apple"``, ``"pick_bowl"``, ``"open_fridge"``, ``"close_fridge"``, ``"open_drawer"`` or
            ``"close_drawer"``.
        obs_mode: ``"rgb"`` (``head_rgb``, ``wrist_rgb`` and ``state``) or ``"state"`` (``state`` only; nothing
            is rendered).
        image_size: side of the square camera images (MS-HAB: 128).
        render_mode: ``None`` or ``"rgb_array"`` (a 384x384 over-the-shoulder view).
        shader: SAPIEN shader pack for the cameras (``"minimal"`` is the fastest on CPU lavapipe).
        layout: overrides of :class:`SetTableLayout` fields (JSON-friendly dict).
        spawn: overrides of :class:`SpawnConfig` fields (lists for the tuple fields).

    Returns:
        :class:`dt_gym.envs.maniskill.adapter.FetchGymAdapter` (``env.unwrapped`` of a ``gym.make`` env).
    """
    from dt_gym.envs.maniskill.adapter import FetchGymAdapter, check_obs_mode, check_render_mode
    from dt_gym.envs.maniskill.drawer_labeller import DRAWER_SUBTASKS, make_drawer_labeller
    from dt_gym.envs.maniskill.experts import make_set_table_expert
    from dt_gym.envs.maniskill.fridge_labeller import FRIDGE_SUBTASKS, make_fridge_labeller
    from dt_gym.envs.maniskill.pick_labeller import PICK_SUBTASKS, make_pick_labeller

    check_obs_mode(obs_mode)
    check_render_mode(render_mode)
    if not isinstance(image_size, int) or not 16 <= image_size <= 1024:
        raise ValueError(f"image_size must be an int in [16, 1024], got {image_size!r}")
    lay = SetTableLayout(**(layout or {}))
    spw = SpawnConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in (spawn or {}).items()})
    sim = FetchSetTableEnv(
        subtask=subtask, layout=lay, spawn=spw,
        obs_mode="rgb" if obs_mode == "rgb" else "state_dict",
        control_mode="pd_joint_delta_pos", reward_mode="sparse", render_mode=render_mode,
        sim_backend="physx_cpu", render_backend="cpu",
        sensor_configs={"width": image_size, "height": image_size, "shader_pack": shader},
        human_render_camera_configs={"shader_pack": shader},
    )
    return FetchGymAdapter(sim, task=sim.subtask.name, instruction=sim.subtask.instruction, obs_mode=obs_mode,
                           horizon=sim.subtask.horizon, expert_factory=make_set_table_expert,
                           labeller_factory={**dict.fromkeys(DRAWER_SUBTASKS, make_drawer_labeller),
                                             **dict.fromkeys(PICK_SUBTASKS, make_pick_labeller),
                                             **dict.fromkeys(FRIDGE_SUBTASKS, make_fridge_labeller)
                                             }.get(sim.subtask.name),
                           source="dt_gym synthetic set-table scene (MS-HAB-compatible interface)")
