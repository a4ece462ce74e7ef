"""ManiSkill 3 Fetch environments: MS-HAB's six ``set_table`` subtasks and our offline synthetic set-table scene.

Importing this package is light (registration only); ``mani_skill`` / SAPIEN load when an env is made.
"""

from dt_gym.envs.maniskill.registration import (
    FETCH_SET_TABLE_ENV_IDS,
    MANISKILL_ENV_IDS,
    MSHAB_ENV_IDS,
    register_maniskill_envs,
)

__all__ = ["MANISKILL_ENV_IDS", "MSHAB_ENV_IDS", "FETCH_SET_TABLE_ENV_IDS", "register_maniskill_envs"]
