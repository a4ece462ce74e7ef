"""Deprecated alias of :mod:`dt_gym.envs.pybullet.odometry` (this path goes in the next release)."""

from dt_gym._deprecated import warn_moved

warn_moved(__name__, "dt_gym.envs.pybullet.odometry")

from dt_gym.envs.pybullet.odometry import *  # noqa: E402, F403
from dt_gym.envs.pybullet.odometry import __all__  # noqa: E402, F401
