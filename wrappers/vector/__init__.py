"""Vector-env twins of :mod:`dt_gym.wrappers` (same class names, one batched call for all sub-envs)."""

from dt_gym.wrappers.vector.dt_refine import DTRefineWrapper

__all__ = ["DTRefineWrapper"]
