"""Search-predict-score refinement: its config, candidate sources (AR(1) perturbations, policy samplers), scores,
acceptance rules, the refiner, the simulator oracle and the per-env refinement context."""

from dt_gym.refine.config import RefinerConfig
from dt_gym.refine.refiner import RefineResult, TrajectoryRefiner

__all__ = ["RefinerConfig", "RefineResult", "TrajectoryRefiner"]
