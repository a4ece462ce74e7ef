"""Trajectory world models ``W(cameras, state, actions[H, A]) -> trajectory[H, 7]`` (paper, "Action Refinement
with a Trajectory World Model"): the shared base (:mod:`.base`), one module per architecture (:mod:`.gru`, the
paper's; :mod:`.transformer`, :mod:`.cross_attention`, :mod:`.diffusion`), their config (:mod:`.config`), what
they predict (:mod:`.targets`), the checks of their inputs (:mod:`.inputs`), the analytical forward-kinematics
model that needs no training (:mod:`.fk`) and :mod:`.factory` to build or load any of them.
"""

from dt_gym.models.world_models.base import CHECKPOINT_KIND, ObservationEncoder, TrajectoryWorldModel, WorldModelContext
from dt_gym.models.world_models.config import ARCHS, PRESETS, WorldModelConfig
from dt_gym.models.world_models.factory import build_world_model, load_world_model
from dt_gym.models.world_models.targets import compute_world_model_stats

__all__ = [
    "ARCHS",
    "PRESETS",
    "CHECKPOINT_KIND",
    "WorldModelConfig",
    "WorldModelContext",
    "ObservationEncoder",
    "TrajectoryWorldModel",
    "build_world_model",
    "load_world_model",
    "compute_world_model_stats",
]
