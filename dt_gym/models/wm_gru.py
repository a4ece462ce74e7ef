"""Deprecated alias of :mod:`dt_gym.models.world_models.gru` (this path goes in the next release)."""

from dt_gym._deprecated import warn_moved

warn_moved(__name__, "dt_gym.models.world_models.gru")

from dt_gym.models.world_models.gru import *  # noqa: E402, F403
from dt_gym.models.world_models.gru import __all__  # noqa: E402, F401
