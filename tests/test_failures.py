"""Failure modes from the per-step info stream."""

from dt_gym.evaluation.failures import EpisodeTrace, classify_failure


def trace(task, steps):
    t = EpisodeTrace()
    for s in steps:
        t.update({"task": task, **s})
    return t


def test_failure_modes_per_task():
    assert classify_failure(trace("pick_place", [{"grasped": False}] * 3), False) == "missed grasp"
    assert classify_failure(trace("pick_place", [{"grasped": True}, {"grasped": False}]), False) == "dropped"
    assert classify_failure(trace("pick_place", [{"grasped": False}, {"grasped": True}]), False) == "timeout holding"
    assert classify_failure(trace("pick_place", [{"grasped": True}]), True) == ""
    op = [{"grasped": True, "drawer_opening": 0.05}, {"grasped": True, "drawer_opening": 0.12}]
    assert classify_failure(trace("open_drawer", op), False) == "partial pull"
    assert classify_failure(trace("open_drawer", [*op, {"grasped": False, "drawer_opening": 0.12}]), False) == \
        "released early"
    assert classify_failure(trace("open_drawer", [{"grasped": False, "drawer_opening": 0.0}]), False) == \
        "missed handle"
    push = [{"drawer_opening": 0.25}, {"drawer_opening": 0.10}]
    assert classify_failure(trace("close_drawer", push), False) == "partial push"
    assert classify_failure(trace("close_drawer", push[:1] * 2), False) == "no push"
    t = trace("close_drawer", [{"drawer_opening": 0.2, "robot_collision": True}, {"drawer_opening": 0.2}])
    assert t.collisions == 1 and t.steps == 2


def test_maniskill_pick_and_place_signals_give_the_pick_modes_for_a_foreign_env():
    def ms(steps):  # PickCube-v1's info keys through ForeignEnvAdapter: no "task" entry
        t = EpisodeTrace()
        for s in steps:
            t.update({"is_grasped": s[0], "is_obj_placed": s[1], "is_robot_static": False, "success": False})
        return t

    assert classify_failure(ms([(False, False)] * 3), False) == "missed grasp"
    assert classify_failure(ms([(True, False), (False, False)]), False) == "dropped"
    assert classify_failure(ms([(False, False), (True, False)]), False) == "timeout holding"
    assert classify_failure(ms([(True, False), (True, True)]), False) == "placed, not still"
    assert classify_failure(ms([(True, True)]), True) == ""
    # a grasp signal alone (our Fetch scene reports is_grasped on drawer tasks too) is not a pick-and-place task
    t = EpisodeTrace()
    t.update({"is_grasped": True})
    assert classify_failure(t, False) == "other"


def test_fetch_scene_signals_give_the_drawer_modes():
    """The Fetch set-table scene reports ``is_grasped``, the drawer joint as ``articulation_qpos`` and MS-HAB's
    force budget; before these were read, every failed Fetch close was "no push" and no open "released early"."""
    def fetch(task, steps):
        t = EpisodeTrace()
        for grasped, q, within in steps:
            t.update({"task": task, "is_grasped": grasped, "articulation_qpos": q,
                      "cumulative_force_within_limit": within})
        return t

    assert classify_failure(fetch("close_drawer", [(False, 0.30, True), (False, 0.12, True)]), False) == "partial push"
    assert classify_failure(fetch("close_drawer", [(False, 0.30, True), (False, 0.295, True)]), False) == "no push"
    pull = [(True, 0.0, True), (True, 0.15, True), (False, 0.15, True)]
    assert classify_failure(fetch("open_drawer", pull), False) == "released early"
    assert classify_failure(fetch("open_drawer", pull[:2]), False) == "partial pull"
    # the force limit decides first: once it is passed the episode cannot succeed
    assert classify_failure(fetch("close_drawer", [(False, 0.30, True), (False, 0.12, False)]), False) == \
        "force limit"
    assert classify_failure(fetch("close_drawer", [(False, 0.30, False), (False, 0.0, False)]), True) == ""
    # the drawer ended open but the robot never returned to rest: MS-HAB's success needs both
    t = fetch("open_drawer", pull[:2])
    t.update({"task": "open_drawer", "is_grasped": False, "articulation_qpos": 0.3, "articulation_open": True})
    assert classify_failure(t, False) == "not at rest"
    t.update({"task": "open_drawer", "is_grasped": False, "articulation_qpos": 0.1, "articulation_open": False})
    assert classify_failure(t, False) == "released early"  # the flag of the last step counts
    # a fridge's articulation_qpos is a hinge angle: not read as a drawer opening
    assert fetch("open_fridge", [(False, 1.2, True)]).max_opening == float("-inf")
