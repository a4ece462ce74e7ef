"""Gymnasium environments, installed as ``dt_gym.envs``.

``import dt_gym`` registers every id below with string entry points and JSON-only kwargs; nothing heavy
(PyBullet, SAPIEN, ManiSkill) is imported until an env is made.
"""

from dt_gym.envs.maniskill.registration import MANISKILL_ENV_IDS, register_maniskill_envs
from dt_gym.envs.pybullet.registration import PYBULLET_ENV_IDS, register_pybullet_envs

__all__ = ["ENV_IDS", "PYBULLET_ENV_IDS", "MANISKILL_ENV_IDS", "register_envs", "ForeignEnvAdapter"]

ENV_IDS: list[str] = [*PYBULLET_ENV_IDS, *MANISKILL_ENV_IDS]


def register_envs() -> list[str]:
    """Register all dt_gym ids with gymnasium (idempotent). Returns the ids."""
    register_pybullet_envs()
    register_maniskill_envs()
    return list(ENV_IDS)


def __getattr__(name: str):
    if name == "ForeignEnvAdapter":  # imports gymnasium: loaded on use, so `import dt_gym` stays light
        from dt_gym.envs.foreign import ForeignEnvAdapter

        return ForeignEnvAdapter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
