"""Bring your own robot: user-defined embodiments (JSON, checkpoints, URDF checks), 1..k camera views in the data
pipeline and the models, and ForeignEnvAdapter on an env dt_gym did not write."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from dt_gym.data.episode import Episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter, file_embodiment
from dt_gym.data.windows import WindowDataset
from dt_gym.embodiment import ARX_ARM_JOINTS, ARX_LIFT, FETCH, Embodiment, EmbodimentMismatchError
from dt_gym.envs.errors import EnvError
from dt_gym.envs.foreign import ForeignEnvAdapter
from dt_gym.models.policy_config import PolicyModelConfig
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig
from dt_gym.models.world_models import WorldModelConfig, build_world_model, load_world_model

pytestmark = pytest.mark.usefixtures("one_thread")
JOINTS = ("lift", *ARX_ARM_JOINTS)


def arm(views=("front", "side", "hand"), **changes) -> Embodiment:
    """A user's robot: the ARX analogue's arm bolted down, 7 joint deltas + gripper, ``views`` cameras."""
    base = dict(name="bolted_arm", action_names=[f"d_{j}" for j in JOINTS] + ["grip"], action_scale=[0.05] * 7 + [1.0],
                action_offset=[0.0] * 8, base_model="fixed", base_action=[],
                joint_delta_action=[(j, i) for i, j in enumerate(JOINTS)], gripper_action=[7],
                state_names=[*JOINTS, "x", "y", "z", "qw", "qx", "qy", "qz"],
                joint_state=[(j, i) for i, j in enumerate(JOINTS)], ee_state=list(range(7, 14)), control_dt=0.1,
                base_substeps=1, urdf=str(ARX_LIFT.urdf_path()), ee_frame="ee_link",
                fixed_joints=ARX_LIFT.fixed_joints, image_keys=list(views))
    return Embodiment(**{**base, **changes})


def test_embodiments_round_trip_through_json_the_shipped_ones_included():
    for emb in (ARX_LIFT, FETCH, arm()):
        again = Embodiment.from_json(emb.to_json())
        assert again == emb and hash(again) == hash(emb)
    with pytest.raises(ValueError, match="unknown fields \\['colour'\\]"):
        Embodiment.from_json({**arm().to_json(), "colour": "red"})
    with pytest.raises(ValueError, match="missing fields \\['urdf'\\]"):
        Embodiment.from_json({k: v for k, v in arm().to_json().items() if k != "urdf"})


def test_bad_embodiments_fail_with_one_clear_error(tmp_path):
    arm().check_urdf()
    with pytest.raises(FileNotFoundError, match="URDF not found"):
        arm(urdf=str(tmp_path / "none.urdf")).check_urdf()
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name=")
    with pytest.raises(ValueError, match="does not load in Pinocchio"):
        arm(urdf=str(tmp_path / "broken.urdf")).check_urdf()
    with pytest.raises(ValueError, match="ee_frame 'gripper_tip' is not a frame of arx_lift.urdf"):
        arm(ee_frame="gripper_tip").check_urdf()
    with pytest.raises(ValueError, match=r"joints \['elbow'\] are not in arx_lift.urdf"):
        arm(fixed_joints=[("elbow", 0.0)]).check_urdf()
    with pytest.raises(ValueError, match=r"state indices \[20\] are out of range for 14 state entries"):
        arm(ee_state=list(range(7, 13)) + [20])
    with pytest.raises(ValueError, match="two roles"):
        arm(gripper_action=[0])
    with pytest.raises(ValueError, match="a 'fixed' base needs 0 base channels"):
        arm(base_action=[0])


def tiny_models(emb: Embodiment, size: int = 16):
    S, A = emb.state_dim, emb.action_dim
    torch.manual_seed(0)
    pcfg = PolicyModelConfig(embodiment=emb.name, image_size=size, d_model=16, num_layers=1, num_heads=2,
                             num_inference_steps=2, image_encoder={"channels": [4], "out_dim": 8, "token_grid": 1,
                                                                   "num_keypoints": 2},
                             text=TextConfig(vocabulary=("reach",)))
    stats = {"state": {"mean": [0.0] * S, "std": [1.0] * S}, "actions": {"mean": [0.0] * A, "std": [1.0] * A},
             "trajectory": {"mean": [0.0] * 7, "std": [1.0] * 7}}
    policy = TrajectoryGuidedPolicyModel(pcfg, stats, embodiment=emb)
    wcfg = WorldModelConfig(embodiment=emb.name, image_size=size, width=16, depth=1, num_heads=2, state_hidden=16,
                            image_encoder={"channels": [4], "out_dim": 8, "token_grid": 1, "num_keypoints": 2})
    wm = build_world_model(wcfg, stats, emb)
    return policy, wm


@pytest.mark.parametrize("views", [("front",), ("front", "side", "hand")])
def test_models_read_the_embodiments_camera_views_and_checkpoints_describe_the_robot(views, tmp_path):
    emb = arm(views)
    policy, wm = tiny_models(emb)
    obs = {v: torch.randint(0, 255, (2, 16, 16, 3), dtype=torch.uint8) for v in views}
    obs["state"] = torch.zeros(2, emb.state_dim)
    obs["state"][:, 10] = 1.0
    a, traj = policy.sample({**obs, "instruction": ["reach"] * 2}, generator=torch.Generator().manual_seed(0))
    assert a.shape == (2, 16, 8) and traj.shape == (2, 16, 7)
    pred = wm.predict(obs, a)
    assert pred.shape == (2, 16, 7) and torch.isfinite(pred).all()
    with pytest.raises(ValueError, match=f"obs is missing \\['{views[-1]}'\\]"):
        wm.encode({k: v for k, v in obs.items() if k != views[-1]})
    # the checkpoints carry the whole embodiment: they load with no registry entry for "bolted_arm"
    policy.save_pretrained(tmp_path / "policy")
    wm.save_pretrained(tmp_path / "wm")
    p2 = TrajectoryGuidedPolicyModel.from_pretrained(tmp_path / "policy")
    w2 = load_world_model(tmp_path / "wm")
    assert p2.embodiment == emb and w2.embodiment == emb
    torch.testing.assert_close(w2.predict(obs, a), pred)
    with pytest.raises(EmbodimentMismatchError, match="made for embodiment .bolted_arm., not .arx_lift_analogue."):
        load_world_model(tmp_path / "wm", embodiment=ARX_LIFT)


def test_episode_files_hold_any_camera_views_and_the_whole_embodiment(tmp_path):
    emb, T, rng = arm(("front", "hand")), 20, np.random.default_rng(0)
    ep = Episode(state=rng.normal(size=(T + 1, 14)).astype(np.float32), actions=np.zeros((T, 8), np.float32),
                 ee_pose_base=np.tile([0.4, 0, 0.6, 1, 0, 0, 0], (T + 1, 1)), base_pose=np.zeros((T + 1, 3)),
                 success=np.zeros(T, bool), images={v: rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8)
                                                    for v in ("front", "hand")})
    with EpisodeWriter(tmp_path / "d.h5", {"env_id": "mine"}, emb.to_json()) as w:
        w.add(ep)
    assert file_embodiment(tmp_path / "d.h5") == emb
    with EpisodeFile(tmp_path / "d.h5") as f:
        back = f.episode(0)
    assert sorted(back.images) == ["front", "hand"] and back.head_rgb is None
    np.testing.assert_array_equal(back.images["hand"], ep.images["hand"])
    item = WindowDataset([back], horizon=16)[0]
    assert item["front"].shape == (8, 8, 3) and "hand" in item and "head_rgb" not in item


class NestedEnv(gym.Env):
    """A foreign env: nested, batched (1, ...) observations, its own success key, no dt_gym info."""

    def __init__(self, action_dim=8):
        self.action_space = gym.spaces.Box(-1, 1, (action_dim,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "agent": gym.spaces.Dict({"qpos": gym.spaces.Box(-5, 5, (1, 7)), "qvel": gym.spaces.Box(-5, 5, (1, 7))}),
            "cams": gym.spaces.Dict({"front": gym.spaces.Box(0, 255, (1, 12, 12, 3), np.uint8)})})
        self.q = np.zeros(7)

    def _obs(self):
        return {"agent": {"qpos": torch.as_tensor(self.q[None], dtype=torch.float32),
                          "qvel": torch.zeros(1, 7)},
                "cams": {"front": torch.zeros(1, 12, 12, 3, dtype=torch.uint8)}}

    def reset(self, *, seed=None, options=None):
        self.q = np.array([0.2, 0.1, 1.8, 1.4, -0.3, 0.2, 0.1])
        return self._obs(), {}

    def step(self, action):
        self.q = self.q + 0.05 * np.asarray(action)[:7]
        return self._obs(), torch.tensor([0.0]), torch.tensor([False]), torch.tensor([False]), {"done_ok": True}


def test_foreign_env_adapter_builds_dt_gym_observations_and_infos():
    emb = arm(("front",), state_names=[*JOINTS, *(f"v{i}" for i in range(7)), "x", "y", "z", "qw", "qx", "qy", "qz"],
              ee_state=list(range(14, 21)))
    env = ForeignEnvAdapter(NestedEnv(), emb, views={"front": "cams/front"},
                            state=["agent/qpos", "agent/qvel", "ee_pose_base"], success="done_ok")
    assert env.observation_space["front"].shape == (12, 12, 3) and env.observation_space["state"].shape == (21,)
    obs, info = env.reset(seed=0)
    assert obs["front"].shape == (12, 12, 3) and obs["state"].dtype == np.float32
    from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

    fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment=emb.name), emb)
    np.testing.assert_allclose(info["ee_pose_base"], fk.ee_from_state(obs["state"][None].astype(float))[0], atol=1e-5)
    assert np.array_equal(info["base_pose"], np.zeros(3)) and info["is_success"] is False
    obs, reward, term, trunc, info = env.step(np.ones(8, np.float32))
    assert isinstance(reward, float) and term is False and info["is_success"] is True
    with pytest.raises(EnvError, match="does not fit embodiment 'bolted_arm'"):
        ForeignEnvAdapter(NestedEnv(action_dim=6), emb, views={"front": "cams/front"}, state=["agent/qpos"])
    bad = ForeignEnvAdapter(NestedEnv(), emb, views={"front": "cams/front"}, state=["agent/qpos", "ee_pose_base"])
    with pytest.raises(EnvError, match="assembled state has 14 entries, embodiment 'bolted_arm' has 21"):
        bad.reset(seed=0)
    with pytest.raises(EnvError, match="must name exactly the embodiment's camera views"):
        ForeignEnvAdapter(NestedEnv(), emb, views={"top": "cams/front"}, state=["agent/qpos"])
    with pytest.raises(KeyError, match="no 'back' at 'cams/back'"):
        ForeignEnvAdapter(NestedEnv(), emb, views={"front": "cams/back"},
                          state=["agent/qpos", "agent/qvel", "ee_pose_base"], image_shape=(12, 12)).reset(seed=0)


class _ImageEnv(NestedEnv):
    """NestedEnv whose camera returns what the test sets (float images, RGBA, other dtypes)."""

    image = np.zeros((12, 12, 3), np.uint8)

    def _obs(self):
        return {**super()._obs(), "cams": {"front": self.image[None]}}


def _adapt(env, **kwargs):
    emb = arm(("front",), state_names=[*JOINTS, *(f"v{i}" for i in range(7)), "x", "y", "z", "qw", "qx", "qy", "qz"],
              ee_state=list(range(14, 21)))
    return ForeignEnvAdapter(env, emb, views={"front": "cams/front"},
                             state=["agent/qpos", "agent/qvel", "ee_pose_base"], **kwargs)


def test_foreign_env_adapter_refuses_data_that_would_be_silently_wrong():
    # a misspelled success key: one error at the first step (is_success would be False forever)
    env = _adapt(NestedEnv(), success="done_okk")
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"no success key 'done_okk'.*\['done_ok'\]"):
        env.step(np.zeros(8, np.float32))
    # float images in [0, 1] are scaled, not cast to black; RGBA drops alpha; others are refused by name
    raw = _ImageEnv()
    env = _adapt(raw, success="done_ok")
    raw.image = np.full((12, 12, 3), 0.5, np.float32)
    assert env.reset(seed=0)[0]["front"].dtype == np.uint8 and int(env.reset(seed=0)[0]["front"].max()) == 128
    raw.image = np.full((12, 12, 4), 7, np.uint8)
    assert env.reset(seed=0)[0]["front"].shape == (12, 12, 3)
    for image, match in ((np.full((12, 12, 3), 3.0, np.float32), r"float image with values in \[3, 3\]"),
                         (np.zeros((12, 12, 3), np.uint16), "dtype uint16"),
                         (np.zeros((12, 12, 1), np.uint8), r"\(H, W, 3\) RGB")):
        raw.image = image
        with pytest.raises(EnvError, match=f"view 'front'.*{match}|{match}"):
            env.reset(seed=0)
    # actions are checked like dt_gym's own envs: shape, NaN, range (the inner env would clip silently)
    raw.image = np.zeros((12, 12, 3), np.uint8)
    env.reset(seed=0)
    for action, match in ((np.zeros(7), "shape"), (np.full(8, np.nan), "NaN or inf in channels"),
                          (np.full(8, 1.5), "outside the action space"), ("left", "must be numbers")):
        with pytest.raises(ValueError, match=match):
            env.step(action)


@pytest.mark.parametrize("changes,match", [
    ({"action_names": "abcdefgh"}, "action_names must be a list, got str"),
    ({"action_scale": [float("nan")] * 8}, "action_scale must be finite numbers"),
    ({"action_offset": [float("inf")] + [0.0] * 7}, "action_offset must be finite numbers"),
    ({"base_substeps": 1.5}, "base_substeps must be an integer >= 1"),
    ({"control_dt": float("nan")}, "control_dt must be a finite number > 0"),
    ({"gripper_action": [True]}, "gripper_action must be integer indices"),
    ({"joint_state": [("lift", False)]}, r"joint_state must be \(joint name, integer index\) pairs"),
    ({"state_names": ["lift", 3]}, "state_names must be non-empty strings"),
    ({"urdf": "pkg:dt_gym.assets/../../../etc/robot.urdf"}, "without '..'"),
    ({"urdf": "pkg:../x.urdf"}, "a dotted package name"),
    ({"urdf": 5}, "urdf must be a non-empty string"),
])
def test_embodiments_refuse_nonsense_fields(changes, match):
    with pytest.raises(ValueError, match=match):
        arm(**changes)


def test_a_world_model_for_another_robot_with_the_same_layout_is_refused(tmp_path):
    """Same names, scales and time step, another EE frame / base model / URDF: the layout check alone let it in."""
    import gymnasium as gym

    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper

    _, wm = tiny_models(ARX_LIFT)
    wm.save_pretrained(tmp_path / "wm")
    other = ARX_LIFT.replace(ee_frame="link6")
    assert other.layout() == ARX_LIFT.layout()
    with pytest.raises(EmbodimentMismatchError, match=r"ee_frame: checkpoint .* has 'ee_link', expected 'link6'"):
        load_world_model(tmp_path / "wm", embodiment=other)
    with pytest.raises(EmbodimentMismatchError, match="urdf"):
        load_world_model(tmp_path / "wm", embodiment=ARX_LIFT.replace(urdf=str(ARX_LIFT.urdf_path())))
    env = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state"), 16, 8)
    _, wm_other = tiny_models(ARX_LIFT.replace(base_model="holonomic", ee_frame="link6"))
    with pytest.raises(EmbodimentMismatchError, match="world model was made for .*ee_frame"):
        DTRefineWrapper(env, wm_other, planner="fk")
    env.close()
    assert load_world_model(tmp_path / "wm", embodiment=ARX_LIFT).embodiment == ARX_LIFT
