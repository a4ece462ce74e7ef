"""Build or load a trajectory world model of any architecture.

Importing this module imports every architecture, so each has registered its ``arch`` name with
:func:`dt_gym.models.world_models.base.architecture`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from dt_gym.embodiment import Embodiment
from dt_gym.models.world_models import cross_attention, diffusion, gru, transformer  # noqa: F401  (register)
from dt_gym.models.world_models.base import TrajectoryWorldModel, architecture
from dt_gym.models.world_models.config import WorldModelConfig

__all__ = ["build_world_model", "load_world_model"]


def build_world_model(config: WorldModelConfig, stats: dict, embodiment: Embodiment | None = None
                      ) -> TrajectoryWorldModel:
    """An untrained world model of ``config.arch`` with standardization statistics ``stats``."""
    return architecture(config.arch)(config, stats, embodiment)


def load_world_model(directory: str | Path, embodiment: Embodiment | str | None = None,
                     map_location: str | torch.device = "cpu") -> TrajectoryWorldModel:
    """Rebuild a world model from a checkpoint directory.

    Args:
        directory: written by :meth:`TrajectoryWorldModel.save_pretrained`.
        embodiment: the layout the caller will feed (an env's); raises
            :class:`~dt_gym.embodiment.EmbodimentMismatchError` if the checkpoint was made for another one.
            ``None`` trusts the checkpoint's embodiment name.
        map_location: device for the weights.
    """
    return TrajectoryWorldModel.from_pretrained(directory, embodiment, map_location)
