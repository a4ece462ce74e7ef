"""State-only expert labels of the Fetch scene's fridge door (``env.unwrapped.make_labeller()``): on the clean
expert's own states they say what the script did, from a perturbed state they finish the task, labelling reads the
state without changing it, and every set-table subtask now has a labeller of its kind."""

import gymnasium as gym
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.env_attrs import env_attr
from dt_gym.envs.maniskill.adapter import FetchGymAdapter
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.envs.maniskill.drawer_labeller import DrawerLabeller
from dt_gym.envs.maniskill.fridge_labeller import FridgeLabeller
from dt_gym.envs.maniskill.pick_labeller import PickLabeller
from dt_gym.experiments.relabel_check import agreement, recovery, recovery_row

pytestmark = [pytest.mark.maniskill, pytest.mark.usefixtures("one_thread"),
              pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),
              pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))]
IDS = ("dt_gym/FetchSetTable-OpenFridge-v0", "dt_gym/FetchSetTable-CloseFridge-v0")
# Tuned on seeds 300000..300005 (grip 100%, motion 90.1% open / 85.9% close) and recoveries 310000..310009; the
# fresh-seed figures are in docs/results.md "State-only labels for the Fetch scene". The labels part from the script
# where it waits a fixed count (5 steps to close, 10 backing steps) or moves relative to where a move began (the
# close's retract).
GRIP, MOTION = 0.98, 0.8


@pytest.mark.parametrize("env_id", IDS)
def test_fridge_labels_agree_with_what_the_clean_script_did(env_id):
    ag = agreement(env_id, [300000])
    assert ag["unlabelable"] == {} and ag["steps"] > 100
    assert ag["grip"] >= GRIP and ag["motion"] >= MOTION, ag
    phases = {"approach", "descend", "rest", "done"} | ({"close", "pull", "release", "lift", "out"} if "Open" in env_id
                                                         else {"push", "retract"})
    assert phases <= set(ag["phases"]), ag["phases"]


# the clean script needs ~130..170 of the 200 steps: a detour before the switch leaves too little, so the check runs
# 100 steps past the limit (the relabel-check table counts the successes within it apart)
@pytest.mark.parametrize("env_id, seed", [(IDS[0], 310005), (IDS[1], 310001)])
def test_the_fridge_labeller_finishes_a_perturbed_episode(env_id, seed):
    episodes = recovery(env_id, [seed], noise="high", k_range=(5, 50), extra_steps=100)
    row = recovery_row(episodes)
    assert row["episodes"] == 1 and row["successes"] == 1, episodes
    assert episodes[0].switch >= 5 and episodes[0].limit == 200


def test_fridge_labelling_reads_the_state_and_every_subtask_has_its_labeller():
    env = gym.make(IDS[1], obs_mode="state")
    u = env.unwrapped
    env.reset(seed=300000)
    labeller = u.make_labeller()
    assert isinstance(labeller, FridgeLabeller)
    for _ in range(3):
        env.step(env.action_space.sample())
    before = (u.sim_env.agent.robot.get_qpos().clone(), u.sim_env.articulation.qpos.clone())
    a, b = labeller.label(), labeller.label()
    assert a.shape == (13,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1) and np.array_equal(a, b)
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
               zip(before, (u.sim_env.agent.robot.get_qpos(), u.sim_env.articulation.qpos)))
    with pytest.raises(TypeError, match="close_fridge"):
        DrawerLabeller(u)
    # an adapter built without a labeller factory (another ManiSkill scene) says it has none
    bare = FetchGymAdapter(u.sim_env, task="close_fridge", instruction="", obs_mode="state", horizon=200,
                           expert_factory=None)
    assert env_attr(bare, "make_labeller") is None
    env.close()
    kinds = {"OpenDrawer": DrawerLabeller, "CloseDrawer": DrawerLabeller, "PickBowl": PickLabeller,
             "PickApple": PickLabeller, "OpenFridge": FridgeLabeller, "CloseFridge": FridgeLabeller}
    for name, kind in kinds.items():
        other = gym.make(f"dt_gym/FetchSetTable-{name}-v0", obs_mode="state")
        other.reset(seed=300000)
        assert type(other.unwrapped.make_labeller()) is kind, name
        other.close()
