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


def test_intended_actions_are_dart_labels_of_the_noisy_path():
    """The Fetch expert reports the action it meant before the noise; ``record_windows(labels="intended")`` cuts
    those (not the executed, noisy ones) into windows at every state, and refuses a noise with waypoint offsets
    (the expert would mean to reach the wrong place). The privileged state is the drawer's opening, which no
    observed quantity holds while the base pulls the handle along."""
    from dt_gym.experiments.state_ceiling import record_windows

    env_id, seed, steps = "dt_gym/FetchSetTable-OpenDrawer-v0", 3, 30
    env = gym.make(env_id, obs_mode="state", max_episode_steps=steps)
    obs, info = env.reset(seed=seed)
    opening = env.get_wrapper_attr("privileged_state")()
    assert opening.shape == (1,) and opening[0] == pytest.approx(info["articulation_qpos"], abs=1e-6)
    expert = env.unwrapped.make_expert(noise=ExpertNoise.preset("actuation"), seed=seed)
    meant, done, executed = [], [], []
    while not done:
        a = expert.act(obs, info)
        meant.append(expert.intended_action.copy())
        executed.append(a)
        obs, _, _, truncated, info = env.step(a)
        done = truncated or expert.done
    env.close()
    meant, executed = np.stack(meant), np.stack(executed)
    assert np.abs(meant - executed).mean() > 0.02  # the noise is there
    record, arrays = record_windows(env_id, [seed], noise="actuation", max_steps=steps, labels="intended")
    assert record["labels"] == "intended" and record["windows"] == len(meant) == steps
    assert arrays["inputs"].shape == (steps, 43)
    np.testing.assert_allclose(arrays["targets"][:, 0], meant, atol=1e-6)
    np.testing.assert_allclose(arrays["targets"][0, :16], meant[:16], atol=1e-6)
    assert arrays["mask"][-1].sum() == 1  # the last state's chunk holds one action, the rest is padding
    with pytest.raises(ValueError, match="without waypoint offsets"):
        record_windows(env_id, [seed], noise="medium", max_steps=5, labels="intended")


def test_views_rendered_on_demand_in_state_mode_are_the_rgb_observation():
    """``render_views()`` of an env made with ``obs_mode="state"`` (no per-step rendering) gives the very pixels the
    rgb observation of the same state has, so frames can be recorded only where they are wanted."""
    rgb = gym.make("dt_gym/FetchSetTable-CloseDrawer-v0", image_size=32)
    state = gym.make("dt_gym/FetchSetTable-CloseDrawer-v0", image_size=32, obs_mode="state")
    obs, _ = rgb.reset(seed=4)
    state.reset(seed=4)
    a = np.zeros(13, np.float32)
    a[11] = 0.5  # drive: the views change
    for _ in range(3):
        obs, *_ = rgb.step(a)
        seen = state.step(a)[0]
    assert set(seen) == {"state"}
    views = state.unwrapped.render_views()
    assert set(views) == {"head_rgb", "wrist_rgb"}
    for k, v in views.items():
        assert v.shape == (32, 32, 3) and v.dtype == np.uint8 and v.std() > 0
        np.testing.assert_array_equal(v, obs[k])
    rgb.close()
    state.close()
