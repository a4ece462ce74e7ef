"""State-only expert labels of the Fetch scene's picks (``env.unwrapped.make_labeller()``): on the clean expert's own
states they say what the script did, from a perturbed state they finish the pick, and an object that fell off its
support is refused with a reason instead of labelled."""

import gymnasium as gym
import pytest

import dt_gym  # noqa: F401
from dt_gym.envs.errors import LabelUnavailable
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.envs.maniskill.pick_labeller import PickLabeller
from dt_gym.experiments.relabel_check import agreement, recovery, recovery_row

pytestmark = [pytest.mark.maniskill, pytest.mark.usefixtures("one_thread"),
              pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),
              pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))]
# Measured over 20 clean episodes per pick (seeds 301000+, `dt-gym exp relabel-check`, docs/results.md "State-only
# labels for the Fetch scene"): grip 99.5% each, motion 95.6% (bowl) / 85.8% (apple); the bounds leave room for the
# one seed tested here.
BOUNDS = {"dt_gym/FetchSetTable-PickBowl-v0": (0.98, 0.9), "dt_gym/FetchSetTable-PickApple-v0": (0.98, 0.8)}


@pytest.mark.parametrize("env_id", sorted(BOUNDS))
def test_pick_labels_agree_with_what_the_clean_script_did(env_id):
    ag = agreement(env_id, [300000])
    grip, motion = BOUNDS[env_id]
    assert ag["unlabelable"] == {} and ag["steps"] > 80
    assert ag["grip"] >= grip and ag["motion"] >= motion, ag
    assert {"approach", "descend", "close", "lift", "rest", "done"} <= set(ag["phases"])


def test_the_pick_labeller_finishes_a_perturbed_bowl_pick():
    episodes = recovery("dt_gym/FetchSetTable-PickBowl-v0", [310002], noise="high", k_range=(5, 50))
    assert recovery_row(episodes)["successes"] == 1, episodes


def test_a_dropped_object_is_refused_with_its_reason():
    env = gym.make("dt_gym/FetchSetTable-PickBowl-v0", obs_mode="state")
    env.reset(seed=300000)
    labeller = env.unwrapped.make_labeller()
    assert isinstance(labeller, PickLabeller)
    a = labeller.label()
    assert a.shape == (13,) and labeller.phase == "approach"
    bowl = env.unwrapped.sim_env.scene_builder.bowl
    pose = bowl.pose.raw_pose.clone()
    pose[0, 2] = 0.05  # on the floor, below the drawer it stood in
    bowl.pose = bowl.pose.create_from_pq(p=pose[:, :3], q=pose[:, 3:])
    with pytest.raises(LabelUnavailable) as e:
        labeller.label()
    assert e.value.reason == "object_dropped"
    env.close()
    with pytest.raises(TypeError, match="open_drawer"):
        PickLabeller(gym.make("dt_gym/FetchSetTable-OpenDrawer-v0", obs_mode="state"))
