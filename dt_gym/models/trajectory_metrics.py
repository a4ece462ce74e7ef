"""Deprecated alias of :mod:`dt_gym.evaluation.trajectory_metrics` (this path goes in the next release)."""

from dt_gym._deprecated import warn_moved

warn_moved(__name__, "dt_gym.evaluation.trajectory_metrics")

from dt_gym.evaluation.trajectory_metrics import *  # noqa: E402, F403
from dt_gym.evaluation.trajectory_metrics import __all__  # noqa: E402, F401
