"""DreamTrajectoryPolicy: the chunk queue, SB3 predict (batched, unbatched, episode_start), variants, refinement,
checkpoint loading, and stable-baselines3's evaluate_policy on a VecEnv."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import dt_gym  # noqa: F401
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.policy_config import PolicyModelConfig
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig
from dt_gym.models.world_models.fk import AnalyticalFKModel
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig

ENV = "dt_gym/ArxLift-OpenDrawer-v0"
IMG = 32


def tiny_model(guidance=True):
    torch.manual_seed(0)
    cfg = PolicyModelConfig(image_size=(IMG, IMG), d_model=32, num_layers=1, num_heads=2, num_inference_steps=2,
                            trajectory_guidance=guidance, image_encoder={"channels": [8, 16], "out_dim": 32,
                                                                         "token_grid": 2, "num_keypoints": 4},
                            text=TextConfig(vocabulary=("open", "the", "drawer")))
    S, A = ARX_LIFT.state_dim, ARX_LIFT.action_dim
    stats = {"state": {"mean": [0.0] * S, "std": [1.0] * S}, "actions": {"mean": [0.0] * A, "std": [0.3] * A},
             "trajectory": {"mean": [0.4, 0.0, 0.7, 0.5, 0.0, 0.5, 0.0], "std": [0.1] * 7}}
    return TrajectoryGuidedPolicyModel(cfg, stats)


class CountingModel:
    def __init__(self, model):
        self.model, self.calls = model, []

    def __getattr__(self, k):
        return getattr(self.model, k)

    def eval(self):
        return self

    def sample(self, obs, **kw):
        self.calls.append(obs["state"].shape[0])
        return self.model.sample(obs, **kw)


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV, image_size=IMG)
    yield e
    e.close()


def test_select_action_replans_every_execute_steps(env):
    counting = CountingModel(tiny_model())
    policy = DreamTrajectoryPolicy(counting, execute=4, instruction="open the drawer")
    obs, info = env.reset(seed=0)
    for _ in range(9):
        a = policy.select_action(obs)
        assert a.shape == (11,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        obs, *_ = env.step(a)
    assert counting.calls == [1, 1, 1]  # steps 0, 4, 8
    policy.reset()
    policy.select_action(obs)
    assert counting.calls == [1, 1, 1, 1]
    assert policy.variant == "traj"


def test_predict_batched_and_episode_start(env):
    counting = CountingModel(tiny_model())
    policy = DreamTrajectoryPolicy(counting, execute=3, instruction="open the drawer")
    obs, _ = env.reset(seed=1)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    a, state = policy.predict(batch, episode_start=np.array([True, True]))
    assert a.shape == (2, 11) and state is None and counting.calls == [2]  # both envs in ONE call
    policy.predict(batch, episode_start=np.array([False, False]))
    assert counting.calls == [2]
    policy.predict(batch, episode_start=np.array([False, True]))  # only env 1 restarts
    assert counting.calls == [2, 1]
    single, _ = policy.predict(obs)
    assert single.shape == (11,)


def test_deterministic_predictions_repeat(env):
    obs, _ = env.reset(seed=2)
    policy = DreamTrajectoryPolicy(tiny_model(), instruction="open the drawer")
    a1, t1 = policy.predict_chunk(obs, deterministic=True)
    a2, t2 = policy.predict_chunk(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(t1, t2)
    a3, _ = policy.predict_chunk(obs)
    a4, _ = policy.predict_chunk(obs)  # the running generator moves on: a new sample
    assert a1.shape == (16, 11) and t1.shape == (16, 7) and not np.array_equal(a3, a4)


def test_dt_variant_refines_with_one_world_model_call(env):
    class CountingFK(AnalyticalFKModel):
        calls = 0

        def rollout(self, ctx, actions):
            CountingFK.calls += 1
            assert actions.shape == (2, 8, 16, 11)
            return super().rollout(ctx, actions)

    policy = DreamTrajectoryPolicy(tiny_model(), CountingFK(embodiment=ARX_LIFT),
                                   RefinerConfig(num_candidates=8, seed=0), instruction="open the drawer")
    assert policy.variant == "dt"
    obs, _ = env.reset(seed=3)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    actions, traj = policy.predict_chunk(batch)
    assert CountingFK.calls == 1 and actions.shape == (2, 16, 11)
    res = policy.last_refine
    assert torch.all(res.scores[torch.arange(2), res.index] >= res.scores[:, 0])
    assert set(policy.last_timing) == {"policy_ms", "world_model_ms", "refiner_ms"}


def test_variant_errors_and_instruction_handling(env):
    with pytest.raises(ValueError, match="trajectory_guidance=False"):
        DreamTrajectoryPolicy(tiny_model(guidance=False), AnalyticalFKModel(embodiment=ARX_LIFT))
    ao = DreamTrajectoryPolicy(tiny_model(guidance=False), instruction="open the drawer")
    assert ao.variant == "action_only"
    obs, _ = env.reset(seed=0)
    a, traj = ao.predict_chunk(obs)
    assert traj is None and a.shape == (16, 11)
    with pytest.raises(ValueError, match="no instruction"):
        DreamTrajectoryPolicy(tiny_model()).predict_chunk(obs)
    with pytest.raises(ValueError, match="missing"):
        ao.predict_chunk({"state": obs["state"]})
    with pytest.raises(ValueError, match="execute"):
        DreamTrajectoryPolicy(tiny_model(), execute=17)


def test_from_pretrained_round_trip(tmp_path, env):
    model = tiny_model()
    model.save_pretrained(tmp_path / "policy")
    policy = DreamTrajectoryPolicy.from_pretrained(tmp_path / "policy", instruction="open the drawer")
    obs, _ = env.reset(seed=4)
    a, _ = policy.predict_chunk(obs, deterministic=True)
    ref, _ = DreamTrajectoryPolicy(model, instruction="open the drawer").predict_chunk(obs, deterministic=True)
    np.testing.assert_allclose(a, ref, atol=1e-6)


def test_sb3_evaluate_policy_on_a_vecenv():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    venv = make_vec_env(ENV, n_envs=2, env_kwargs={"image_size": IMG, "max_episode_steps": 12})
    policy = DreamTrajectoryPolicy(tiny_model(), execute=4, instruction="open the drawer")
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(n == 12 for n in lengths)
    venv.close()


def test_sb3_evaluate_policy_reads_each_episodes_instruction_from_the_observation():
    """Run verbatim, evaluate_policy passes only observations; with InstructionObservation every replan of every
    env is conditioned on its own episode's instruction, across auto-resets that draw a new fruit."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    from dt_gym.wrappers import InstructionObservation

    venv = make_vec_env("dt_gym/ArxLift-PickPlace-v0", n_envs=2, wrapper_class=InstructionObservation, seed=0,
                        env_kwargs={"image_size": IMG, "max_episode_steps": 4})
    checks = []

    class Spy(DreamTrajectoryPolicy):
        def _plan(self, obs, texts, deterministic, env_indices):
            checks.extend((t, venv.envs[i].unwrapped.instruction) for t, i in zip(texts, env_indices))
            return super()._plan(obs, texts, deterministic, env_indices)

    policy = Spy(tiny_model(), execute=2)  # no default instruction: only the observation carries it
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=8, return_episode_rewards=True)
    assert len(rewards) == 8 and all(n == 4 for n in lengths)
    assert len(checks) >= 16 and all(used == actual for used, actual in checks)
    assert len({actual for _, actual in checks}) > 1  # the fruit (and instruction) changed between episodes
    venv.close()


def test_instruction_encoding_round_trips_and_rejects_bad_input():
    from dt_gym.instructions import decode_instruction, encode_instruction

    enc = encode_instruction("put the pear in the bowl", 32)
    assert enc.dtype == np.uint8 and enc.shape == (32,) and decode_instruction(enc) == "put the pear in the bowl"
    assert decode_instruction(np.stack([enc, encode_instruction("ö", 32)])) == ["put the pear in the bowl", "ö"]
    with pytest.raises(ValueError, match="more than max_bytes=4"):
        encode_instruction("open the drawer", 4)
    with pytest.raises(ValueError, match="not UTF-8"):
        decode_instruction(np.array([0xFF, 0xFE, 0], np.uint8))
    import warnings

    from stable_baselines3.common.env_checker import check_env

    from dt_gym.wrappers import InstructionObservation

    env = InstructionObservation(gym.make(ENV, obs_mode="state"), max_bytes=16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 accepts the space without complaint
        check_env(env, warn=True)
    env.close()


def test_other_camera_resolution_is_resized_to_the_model():
    from dt_gym.models.encoders import resize_images

    img = torch.zeros(1, 48, 48, 3, dtype=torch.uint8)
    img[:, :24] = 200
    small = resize_images(img, 32)
    assert small.shape == (1, 32, 32, 3) and small.dtype == torch.uint8
    assert int(small[0, 0, 0, 0]) == 200 and int(small[0, -1, 0, 0]) == 0
    e = gym.make(ENV, image_size=48)
    obs, _ = e.reset(seed=0)
    policy = DreamTrajectoryPolicy(tiny_model(), instruction="open the drawer")
    a, traj = policy.predict_chunk(obs)
    assert a.shape == (16, 11) and traj.shape == (16, 7)
    e.close()
