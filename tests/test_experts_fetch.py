"""Scripted whole-body Fetch experts on the synthetic set-table scene: they solve each subtask with base motion,
produce valid actions, and, with ExpertNoise, also fail sometimes."""

import gymnasium as gym
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.experts import ExpertNoise, ScriptedExpert

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),
              pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))]

# one seed per subtask (the full 50-seed table comes from dt_gym.experiments.expert_success --suite fetch)
CASES = [("PickApple", 0), ("PickBowl", 0), ("OpenFridge", 1), ("CloseFridge", 1), ("OpenDrawer", 0),
         ("CloseDrawer", 0)]


def _rollout(env, seed, noise=None):
    obs, info = env.reset(seed=seed)
    expert = env.unwrapped.make_expert(noise=noise, seed=seed)
    assert isinstance(expert, ScriptedExpert)
    actions, poses = [], [info["base_pose"]]
    for _ in range(200):
        a = expert.act(obs, info)
        assert a.shape == (13,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
        obs, _, terminated, truncated, info = env.step(a)
        actions.append(a)
        poses.append(info["base_pose"])
        if terminated or truncated:
            break
    return info, np.stack(actions), np.stack(poses)


@pytest.mark.parametrize("task,seed", CASES)
def test_clean_expert_solves_the_subtask_with_base_motion(task, seed):
    env = gym.make(f"dt_gym/FetchSetTable-{task}-v0", obs_mode="state")
    info, actions, poses = _rollout(env, seed)
    env.close()
    assert info["is_success"], {k: v for k, v in info.items() if isinstance(v, bool)}
    travelled = np.sum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1))
    turned = np.sum(np.abs(np.diff(np.unwrap(poses[:, 2]))))
    assert travelled > 0.15 or turned > 0.3  # whole-body: the base moves, not just the arm
    assert np.abs(actions[:, 11:]).max() > 0.05 and np.abs(actions[:, :7]).max() > 0.5


def test_noisy_expert_differs_and_sometimes_fails():
    env = gym.make("dt_gym/FetchSetTable-CloseDrawer-v0", obs_mode="state")
    noise = ExpertNoise.preset("high")
    outcomes, noisy = [], None
    for seed in range(4):
        info, actions, _ = _rollout(env, seed, noise)
        outcomes.append(info["is_success"])
        noisy = actions if noisy is None else noisy
    _, clean, _ = _rollout(env, 0)
    env.close()
    assert not all(outcomes)  # the noisy trials include failures
    n = min(len(clean), len(noisy))
    assert np.abs(clean[:n] - noisy[:n]).mean() > 0.05  # same seed, corrupted actions
    with pytest.raises(ValueError, match="action_std"):
        ExpertNoise(action_std=-1.0)
