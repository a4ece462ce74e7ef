"""Registration of the twelve ManiSkill-backed dt_gym ids (imports nothing heavy: no mani_skill, sapien or torch).

* ``dt_gym/MSHAB-SetTable-<Task>-v0``: the paper's six MS-HAB ``set_table`` subtasks (``PickSubtaskTrain-v0``,
  ``OpenSubtaskTrain-v0``, ``CloseSubtaskTrain-v0`` with the set_table task plans and spawn data); making one
  checks for ``mani_skill``, ``mshab`` and MS-HAB's data first (:mod:`dt_gym.envs.maniskill.mshab`).
* ``dt_gym/FetchSetTable-<Task>-v0``: the same six subtasks with MS-HAB's interface on our synthetic primitive
  kitchen (:mod:`dt_gym.envs.maniskill.env`), which runs offline. Not MS-HAB results.

``<Task>`` is one of ``PickApple``, ``PickBowl``, ``OpenFridge``, ``CloseFridge``, ``OpenDrawer``, ``CloseDrawer``.
"""

from __future__ import annotations

from dt_gym.envs.maniskill.tasks import SUBTASKS

__all__ = ["MANISKILL_ENV_IDS", "MSHAB_ENV_IDS", "FETCH_SET_TABLE_ENV_IDS", "PICK_CUBE_ENV_IDS",
           "register_maniskill_envs"]

# id -> subtask name
MSHAB_ENV_IDS: dict[str, str] = {f"dt_gym/MSHAB-SetTable-{s.id_name}-v0": s.name for s in SUBTASKS.values()}
FETCH_SET_TABLE_ENV_IDS: dict[str, str] = {f"dt_gym/FetchSetTable-{s.id_name}-v0": s.name for s in SUBTASKS.values()}
# ManiSkill's own PickCube-v1 through dt_gym.envs.foreign.ForeignEnvAdapter (the bring-your-own-env proof)
PICK_CUBE_ENV_IDS: dict[str, str] = {"dt_gym/PickCube-JointDelta-v0": "joint_delta",
                                     "dt_gym/PickCube-EEDelta-v0": "ee_delta"}
PICK_CUBE_STEPS = 100
MANISKILL_ENV_IDS: list[str] = [*MSHAB_ENV_IDS, *FETCH_SET_TABLE_ENV_IDS, *PICK_CUBE_ENV_IDS]

_ENTRY_POINTS = {
    **{env_id: "dt_gym.envs.maniskill.mshab:make_mshab_env" for env_id in MSHAB_ENV_IDS},
    **{env_id: "dt_gym.envs.maniskill.env:make_fetch_set_table_env" for env_id in FETCH_SET_TABLE_ENV_IDS},
}


def register_maniskill_envs() -> None:
    """Register the ManiSkill-backed ids with gymnasium (idempotent). String entry points, JSON-only kwargs."""
    import gymnasium as gym

    for env_id, layout in PICK_CUBE_ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="dt_gym.envs.maniskill.pick_cube:make_pick_cube",
                         max_episode_steps=PICK_CUBE_STEPS, kwargs={"layout": layout,
                                                                    "max_episode_steps": PICK_CUBE_STEPS})
    for env_id in [*MSHAB_ENV_IDS, *FETCH_SET_TABLE_ENV_IDS]:
        if env_id in gym.registry:
            continue
        subtask = MSHAB_ENV_IDS.get(env_id) or FETCH_SET_TABLE_ENV_IDS[env_id]
        gym.register(id=env_id, entry_point=_ENTRY_POINTS[env_id], max_episode_steps=SUBTASKS[subtask].horizon,
                     kwargs={"subtask": subtask})
