"""dt_gym: DreamTrajectory as a plug-in layer for Gymnasium.

``import dt_gym`` registers the environments (``dt_gym.envs.ENV_IDS``) and exposes the main classes lazily,
so importing the package never pulls in a simulator.
"""

from dt_gym.envs import ENV_IDS, register_envs

__version__ = "0.1.0"
__all__ = ["ENV_IDS", "register_envs", "__version__"]

register_envs()
