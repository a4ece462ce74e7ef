"""State-only expert labels of the ARX LIFT tasks (``env.unwrapped.make_labeller()``): on the clean expert's own
states they say what the expert did, from perturbed states they finish the task, and a state no scripted recovery
exists for is refused with a reason instead of labelled."""

import gymnasium as gym
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.envs.errors import LabelUnavailable
from dt_gym.envs.pybullet.expert_labels import OPEN, StateLabeller
from dt_gym.experiments.relabel_check import agreement, recovery, recovery_row

pytestmark = pytest.mark.usefixtures("one_thread")
IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")
# Measured over 20 clean episodes per task (seeds 300000+, `dt-gym exp relabel-check`): grip sign 98.4 / 96.9 /
# 95.9 %, motion within 0.3 of the expert's 94.0 / 89.7 / 91.1 % (PickPlace / OpenDrawer / CloseDrawer). The bounds
# leave room for two seeds; the labels part where the expert's fixed waits end a step or two off the state's cue.
GRIP, MOTION = 0.93, 0.85


class _PhaseBlind(StateLabeller):
    """A wrong labeller: the approach command everywhere (never grasps, never carries)."""

    def _label(self):
        self.phase = "approach"
        return self.expert.command(base_goal=self.robot.base_pose_estimate, grip=OPEN)


@pytest.mark.parametrize("env_id", IDS)
def test_labels_agree_with_what_the_clean_expert_did(env_id):
    ag = agreement(env_id, [300000, 300001])
    assert ag["unlabelable"] == {} and ag["steps"] > 100
    assert ag["grip"] >= GRIP and ag["motion"] >= MOTION, ag
    blind = agreement(env_id, [300000], make_labeller=_PhaseBlind)
    assert blind["grip"] < 0.8 and blind["motion"] < 0.6, blind  # the metric tells a wrong labeller apart


@pytest.mark.parametrize("env_id", IDS)
def test_the_labeller_finishes_the_task_from_perturbed_states(env_id):
    episodes = recovery(env_id, [310000, 310001, 310002], noise="high", k_range=(10, 45), random_steps=12,
                        random_scale=0.8)
    row = recovery_row(episodes)
    assert row["episodes"] == 3 and row["successes"] == 3, episodes


def _env(env_id):
    env = gym.make(env_id, obs_mode="state")
    env.reset(seed=300000)
    return env


def test_a_fruit_off_the_table_or_out_of_reach_is_refused_with_its_reason():
    env = _env(IDS[0])
    u = env.unwrapped
    labeller = u.make_labeller()
    p = u.sim.p
    f = u.task.fruit_position()
    p.resetBasePositionAndOrientation(u.task.fruit_body, [f[0], f[1], 0.05], [0, 0, 0, 1])  # on the floor
    with pytest.raises(LabelUnavailable) as e:
        labeller.label()
    assert e.value.reason == "fruit_off_table"
    p.resetBasePositionAndOrientation(u.task.fruit_body, [f[0] + 0.4, f[1], f[2]], [0, 0, 0, 1])  # far side
    with pytest.raises(LabelUnavailable) as e:
        labeller.label()
    assert e.value.reason == "fruit_out_of_reach"
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_labelling_reads_the_state_and_changes_nothing(env_id):
    env = _env(env_id)
    u = env.unwrapped
    labeller = u.make_labeller()
    for _ in range(5):
        env.step(env.action_space.sample())
    before = (u.robot.proprio().copy(), u.robot.get_state()["arm_target"].copy(), u.robot.base_pose_estimate.copy())
    a, b = labeller.label(), labeller.label()
    assert a.shape == (11,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1) and np.array_equal(a, b)
    after = (u.robot.proprio(), u.robot.get_state()["arm_target"], u.robot.base_pose_estimate)
    assert all(np.array_equal(x, y) for x, y in zip(before, after))
    env.close()


def test_agreement_off_the_path_needs_an_expert_that_reports_its_meant_action():
    # the ARX experts correct noise through their waypoints and report no intended_action: one clear error, not a
    # comparison with None
    with pytest.raises(ValueError, match="reports no intended_action"):
        agreement("dt_gym/ArxLift-CloseDrawer-v0", [300000], noise="actuation")
