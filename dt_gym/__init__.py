"""dt_gym: DreamTrajectory as a plug-in layer for Gymnasium.

``import dt_gym`` registers the environments (``dt_gym.envs.ENV_IDS``) when Gymnasium is installed, and exposes
the main classes lazily (``dt_gym.DreamTrajectoryPolicy`` imports :mod:`dt_gym.policy` on first use), so importing
the package pulls in neither a simulator nor torch. The core (policy, models, refiner, data, training) works
without Gymnasium; only ``dt_gym.wrappers`` and ``dt_gym.envs`` need it.
"""

from __future__ import annotations

import importlib

from dt_gym.envs import ENV_IDS

__version__ = "0.1.0"

# public name -> module that defines it (imported on first attribute access)
_LAZY = {
    "DreamTrajectoryPolicy": "dt_gym.policy",
    "VARIANTS": "dt_gym.policy",
    "ModularCameraPolicy": "dt_gym.modular_policy",
    "PixelModularPolicy": "dt_gym.pixel_modular_policy",
    "TrajectoryRefiner": "dt_gym.refine",
    "RefinerConfig": "dt_gym.refine",
    "RefinementContext": "dt_gym.refine.context",
    "SimulatorOracle": "dt_gym.refine.oracle",
    "TrajectoryGuidedPolicyModel": "dt_gym.models.policy_model",
    "PolicyModelConfig": "dt_gym.models.policy_config",
    "TrajectoryWorldModel": "dt_gym.models.world_models",
    "WorldModelConfig": "dt_gym.models.world_models",
    "build_world_model": "dt_gym.models.world_models",
    "load_world_model": "dt_gym.models.world_models",
    "AnalyticalFKModel": "dt_gym.models.world_models.fk",
    "Embodiment": "dt_gym.embodiment",
    "get_embodiment": "dt_gym.embodiment",
    "CheckpointBundle": "dt_gym.bundle",
    "resolve_bundle": "dt_gym.bundle",
    "shipped_bundle": "dt_gym.assets",
    "ChunkedActionWrapper": "dt_gym.wrappers",
    "DTRefineWrapper": "dt_gym.wrappers",
    "InstructionObservation": "dt_gym.wrappers",
    "ForeignEnvAdapter": "dt_gym.envs.foreign",
}

__all__ = ["ENV_IDS", "register_envs", "__version__", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'dt_gym' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


def register_envs() -> list[str]:
    """Register every dt_gym id with Gymnasium (idempotent) and return the ids; needs ``gymnasium``."""
    from dt_gym.envs import register_envs as _register

    return _register()


try:
    import gymnasium  # noqa: F401
except ImportError:  # the core works without Gymnasium; there is just nothing to register with
    pass
else:
    register_envs()
