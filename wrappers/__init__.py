"""Gymnasium wrappers, installed as ``dt_gym.wrappers``: chunked execution and DreamTrajectory refinement.

Vector twins with the same names live in :mod:`dt_gym.wrappers.vector`.
"""

from dt_gym.wrappers.chunked_action import ChunkedActionWrapper
from dt_gym.wrappers.dt_refine import DTRefineWrapper

__all__ = ["ChunkedActionWrapper", "DTRefineWrapper"]
