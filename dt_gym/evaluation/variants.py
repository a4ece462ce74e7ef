"""Deprecated: building variants moved to :meth:`dt_gym.policy.DreamTrajectoryPolicy.from_bundle` and
:func:`dt_gym.bundle.resolve_bundle` (bundles), :func:`dt_gym.assets.shipped_bundle`. This module keeps the old
names working for one release, with a ``DeprecationWarning``.
"""

from __future__ import annotations

from dt_gym._deprecated import warn_moved
from dt_gym.assets import shipped_bundle
from dt_gym.bundle import CheckpointBundle, resolve_bundle

warn_moved(__name__, "dt_gym.bundle (resolve_bundle), dt_gym.assets (shipped_bundle) and "
                     "DreamTrajectoryPolicy.from_bundle")

__all__ = ["Checkpoints", "shipped_bundle", "resolve_checkpoints", "build_variant"]

Checkpoints = CheckpointBundle


def resolve_checkpoints(policy=None, action_only=None, world_model=None) -> CheckpointBundle:
    return resolve_bundle(policy, action_only, world_model)


def build_variant(variant: str, ckpt: CheckpointBundle, execute: int = 8, num_candidates: int | None = None,
                  sigma: float | None = None, seed: int = 0, **refiner_overrides):
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    given = {k: v for k, v in (("num_candidates", num_candidates), ("sigma", sigma)) if v is not None}
    refiner = RefinerConfig(seed=seed, **given, **refiner_overrides)
    return DreamTrajectoryPolicy.from_bundle(ckpt, variant, refiner=refiner, seed=seed, execute=execute)
