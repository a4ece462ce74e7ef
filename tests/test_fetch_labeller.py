"""State-only expert labels of the Fetch scene's drawers (``env.unwrapped.make_labeller()``): on the clean expert's
own states they say what the script did, from perturbed states (before and during contact) they finish the task,
and labelling reads the state without changing it."""

import gymnasium as gym
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.envs.maniskill.drawer_labeller import DrawerLabeller
from dt_gym.experiments.relabel import expert_chunk
from dt_gym.experiments.relabel_check import agreement, recovery, recovery_row

pytestmark = [pytest.mark.maniskill, pytest.mark.usefixtures("one_thread"),
              pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),
              pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))]
IDS = ("dt_gym/FetchSetTable-OpenDrawer-v0", "dt_gym/FetchSetTable-CloseDrawer-v0")
# Measured over 20 clean episodes per drawer (seeds 301000+, `dt-gym exp relabel-check`, docs/results.md "State-only
# labels for the Fetch scene"): grip 100%, motion 98.5% / 95.8%; the bounds leave room for the one seed tested here.
# The labels part from the script where it holds a remembered pose (the retract's start orientation) or waits a
# fixed count.
GRIP, MOTION = 0.98, 0.9


class _ApproachOnly(DrawerLabeller):
    """A wrong labeller: the approach everywhere (drives to the stand-off, never grasps, never pulls)."""

    def label(self, obs=None, info=None):
        h = self._handle()
        self.phase = "approach"
        cmd = next(self.expert.drive_to([h[0] - 0.6, h[1]], 0.0, grip=self.grip), None)
        a = self.motion.action(cmd) if cmd is not None else np.zeros(13)
        return np.clip(a, -1, 1).astype(np.float32)


@pytest.mark.parametrize("env_id", IDS)
def test_labels_agree_with_what_the_clean_script_did(env_id):
    ag = agreement(env_id, [300000])
    assert ag["unlabelable"] == {} and ag["steps"] > 100
    assert ag["grip"] >= GRIP and ag["motion"] >= MOTION, ag
    # every phase of the script is visited and labelled as such
    assert {"approach", "descend", "rest", "done"} <= set(ag["phases"])
    assert ("pull" if "Open" in env_id else "push") in ag["phases"]
    # where the two meet, by what the script was doing: its own pull / push loop against the labeller's phase
    pairs = ag["by_primitive"]
    assert sum(v["steps"] for v in pairs.values()) == ag["steps"]
    act = pairs["pull / pull" if "Open" in env_id else "push / push"]
    assert "drive_to / approach" in pairs and act["motion"] >= 0.9 * act["steps"] > 0
    if "Open" in env_id:
        blind = agreement(env_id, [300000], make_labeller=_ApproachOnly)
        assert blind["motion"] < 0.6, blind  # the metric tells a wrong labeller apart


@pytest.mark.parametrize("env_id", IDS)
def test_the_labeller_finishes_the_drawer_from_perturbed_states(env_id):
    # switch during the approach (k in 10..45) and during contact (k in 60..80: grasp, pull / push); a late switch
    # needs more than the 200 steps the script had, so the contact case runs 100 past the limit
    early = recovery(env_id, [310001], noise="high", k_range=(10, 45), random_steps=12, random_scale=0.8)
    late = recovery(env_id, [310002], noise="high", k_range=(60, 80), random_steps=12, random_scale=0.8,
                    extra_steps=100)
    assert recovery_row(early)["successes"] == 1, early
    row = recovery_row(late)
    assert row["episodes"] == 1 and row["successes"] == 1, late
    assert late[0].switch >= 60 and late[0].limit == 200


def test_labelling_reads_the_state_and_changes_nothing_and_a_chunk_is_undone():
    env = gym.make(IDS[1], obs_mode="state")
    u = env.unwrapped
    env.reset(seed=300000)
    labeller = u.make_labeller()
    for _ in range(5):
        env.step(env.action_space.sample())

    def snapshot():
        return (u.sim_env.agent.robot.get_qpos().clone(), u.sim_env.articulation.qpos.clone(),
                int(u.sim_env._elapsed_steps[0]))

    before = snapshot()
    a, b = labeller.label(), labeller.label()
    assert a.shape == (13,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1) and np.array_equal(a, b)
    after = snapshot()
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(before, after))
    actions, ee, base = expert_chunk(env, labeller, 16)  # the DAgger / DART label: simulated, then undone
    assert actions.shape == (16, 13) and ee.shape == (16, 7) and base.shape == (16, 3)
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(before, snapshot()))
    env.close()
