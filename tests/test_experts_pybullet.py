"""The privileged ARX LIFT experts: clean experts succeed, noisy ones sometimes fail, actions stay in bounds and
the noise is reproducible."""

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the ARX LIFT envs need pybullet")
pytest.importorskip("pinocchio", reason="the experts' IK uses Pinocchio")

import gymnasium as gym  # noqa: E402

import dt_gym  # noqa: E402,F401
from dt_gym.envs.pybullet.env import ArxLiftEnv  # noqa: E402
from dt_gym.experiments.expert_success import run_expert_episodes, success_table  # noqa: E402
from dt_gym.experts import ExpertNoise, ScriptedExpert  # noqa: E402

TASK_IDS = ["dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0"]


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_clean_expert_succeeds(env_id):
    results = run_expert_episodes(env_id, episodes=2, seed0=100, progress=False)
    assert all(r.success for r in results), success_table(results)
    limit = gym.registry[env_id].max_episode_steps
    assert all(r.steps < limit for r in results)


def test_expert_actions_in_bounds_and_done_flag():
    env = ArxLiftEnv(task="pick_place", fruit="pear", obs_mode="state")
    obs, info = env.reset(seed=4)
    expert = env.make_expert()
    assert isinstance(expert, ScriptedExpert) and not expert.done
    phases, grasped_while_carrying = [], False
    for _ in range(200):
        a = expert.act(obs, info)
        assert a.shape == (11,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
        obs, _, terminated, _, info = env.step(a)
        if not phases or phases[-1] != expert.phase:
            phases.append(expert.phase)
        grasped_while_carrying |= expert.phase == "transport" and info["grasped"]
        if terminated or expert.done:
            break
    assert info["is_success"]
    assert grasped_while_carrying  # the fruit is held by both fingers while the base carries it
    # the whole-body script: the base moves between grasp and place (the arm workspace alone cannot reach)
    assert phases[:3] == ["approach", "pre_grasp", "descend"] and "transport" in phases
    env.close()


def test_noisy_expert_fails_sometimes_and_is_reproducible():
    results = run_expert_episodes("dt_gym/ArxLift-OpenDrawer-v0", episodes=6, noise="high", progress=False)
    assert not all(r.success for r in results), success_table(results)
    again = run_expert_episodes("dt_gym/ArxLift-OpenDrawer-v0", episodes=2, noise="high", progress=False)
    assert [(r.success, r.steps) for r in again] == [(r.success, r.steps) for r in results[:2]]


def test_noise_changes_actions_and_rejects_bad_noise():
    env = ArxLiftEnv(task="close_drawer", obs_mode="state")
    obs, info = env.reset(seed=0)
    clean = env.make_expert().act(obs, info)
    noisy = env.make_expert(ExpertNoise.preset("medium"), seed=1).act(obs, info)
    noisy_again = env.make_expert(ExpertNoise.preset("medium"), seed=1).act(obs, info)
    assert not np.allclose(clean, noisy)
    np.testing.assert_array_equal(noisy, noisy_again)
    with pytest.raises(TypeError, match="ExpertNoise"):
        env.make_expert(noise="high")
    env.close()
