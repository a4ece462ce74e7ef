"""PlanErrorTracker: executed EE poses mapped into each chunk's B_t and compared with the plan per waypoint."""

import numpy as np

from dt_gym.evaluation.plan_error import PlanErrorTracker


def pose(x, y, z):
    return np.array([x, y, z, 1.0, 0.0, 0.0, 0.0])


def test_errors_and_bias_per_waypoint_in_the_chunk_frame():
    tr = PlanErrorTracker(horizon=4)
    plan = np.stack([pose(0.1 * (h + 1), 0.0, 0.5) for h in range(4)])  # plan: 10 cm forward per step
    tr.start(0, anchor=[1.0, 2.0, np.pi / 2], plan=plan)  # B_t: base at (1, 2) facing +y
    # the base does not move; the EE goes 8 cm forward per step, i.e. +y in the world, +x in B_t
    for h in range(2):
        tr.step(0, ee_pose_base=pose(0.08 * (h + 1), 0.0, 0.5), base_pose=[1.0, 2.0, np.pi / 2])
    s = tr.summary()
    assert s["count"] == 2 and np.allclose(s["per_waypoint_mm"], [20.0, 40.0])
    assert np.allclose(s["bias_mm"], [[20.0, 0.0, 0.0], [40.0, 0.0, 0.0]])  # the plan leads along x of B_t
    assert np.isclose(s["mean_mm"], 30.0)
    tr.start(1, anchor=[0, 0, 0], plan=None)  # an action-only policy plans nothing: nothing recorded
    tr.step(1, pose(0, 0, 0), [0, 0, 0])
    tr.stop(0)
    tr.step(0, pose(0, 0, 0), [0, 0, 0])
    assert tr.summary()["count"] == 2
