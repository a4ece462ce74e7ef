"""Search-predict-score refinement: AR(1) candidates, trajectory/smoothness scores, the refiner, oracle."""

from dt_gym.refine.refiner import RefinerConfig, RefineResult, TrajectoryRefiner

__all__ = ["RefinerConfig", "RefineResult", "TrajectoryRefiner"]
