"""Gymnasium wrappers, installed as ``dt_gym.wrappers``: chunked execution, DreamTrajectory refinement, and the
instruction as an observation entry (for observation-only loops such as stable-baselines3).

Vector twins with the same names live in :mod:`dt_gym.wrappers.vector`.
"""

from dt_gym.wrappers.chunked_action import ChunkedActionWrapper
from dt_gym.wrappers.dt_refine import DTRefineWrapper
from dt_gym.wrappers.instruction_observation import InstructionObservation
from dt_gym.wrappers.lerobot_sampler import lerobot_batch, lerobot_sampler

__all__ = ["ChunkedActionWrapper", "DTRefineWrapper", "InstructionObservation", "lerobot_sampler", "lerobot_batch"]
