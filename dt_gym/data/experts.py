"""Deprecated alias of :mod:`dt_gym.experts` (this path goes in the next release)."""

from dt_gym._deprecated import warn_moved

warn_moved(__name__, "dt_gym.experts")

from dt_gym.experts import *  # noqa: E402, F403
from dt_gym.experts import __all__  # noqa: E402, F401
