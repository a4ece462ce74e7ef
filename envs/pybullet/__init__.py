"""PyBullet ARX LIFT analogue environments (``dt_gym/ArxLift-*-v0``).

Importing this package does not import pybullet; the env class loads lazily::

    from dt_gym.envs.pybullet import ArxLiftEnv   # imports pybullet now
"""

from dt_gym.envs.pybullet.registration import PYBULLET_ENV_IDS, register_pybullet_envs

__all__ = ["PYBULLET_ENV_IDS", "register_pybullet_envs", "ArxLiftEnv", "RealismConfig"]


def __getattr__(name: str):
    if name == "ArxLiftEnv":
        from dt_gym.envs.pybullet.env import ArxLiftEnv

        return ArxLiftEnv
    if name == "RealismConfig":
        from dt_gym.envs.pybullet.robot import RealismConfig

        return RealismConfig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
