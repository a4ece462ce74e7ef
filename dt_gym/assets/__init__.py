"""Package data: robot URDFs and the shipped default checkpoints (:func:`shipped_bundle`)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["shipped_bundle", "SHIPPED_BUNDLES"]

SHIPPED_BUNDLES = ("arx_lift", "modular")  # modular: a ModularCameraPolicy (dt_gym.modular_policy)


def shipped_bundle(name: str = "arx_lift") -> Path:
    """The checkpoint bundle shipped inside the package (``dt_gym/assets/checkpoints/<name>``: ``policy_traj/``,
    ``policy_action_only/`` and ``world_model/``)."""
    path = Path(str(resources.files("dt_gym.assets") / "checkpoints" / name))
    if not path.is_dir():
        raise FileNotFoundError(f"no shipped checkpoint bundle {name!r} at {path} (shipped: {SHIPPED_BUNDLES}; "
                                f"`dt-gym reproduce --ship` regenerates them)")
    return path
