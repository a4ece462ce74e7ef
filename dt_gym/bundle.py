"""Checkpoint bundles: a directory with ``policy_traj/``, ``policy_action_only/`` and ``world_model/`` checkpoints
(what ``dt-gym reproduce`` writes and what ships in ``dt_gym/assets/checkpoints/arx_lift``).

:func:`resolve_bundle` turns what a user gave (nothing, a bundle, single checkpoints) into one
:class:`CheckpointBundle`; every component the user did not give falls back to the shipped bundle on its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dt_gym.assets import shipped_bundle

__all__ = ["CheckpointBundle", "COMPONENTS", "read_bundle", "resolve_bundle"]

COMPONENTS = ("policy_traj", "policy_action_only", "world_model", "verifier")


@dataclass
class CheckpointBundle:
    """Paths of the three checkpoints a bundle may hold (``None``: not in the bundle)."""

    policy_traj: Path | None = None
    policy_action_only: Path | None = None
    world_model: Path | None = None
    verifier: Path | None = None  # a same-state verifier for the world model (dt-gym train-verifier), optional

    def require(self, component: str, what: str) -> Path:
        """The path of ``component``, or a ``FileNotFoundError`` saying that ``what`` needs it."""
        path = getattr(self, component)
        if path is None:
            raise FileNotFoundError(f"{what} needs a {component} checkpoint, and none was given or found in the "
                                    f"bundle")
        return path


def read_bundle(path: str | Path) -> CheckpointBundle | None:
    """The bundle at ``path``; ``None`` if ``path`` is a single checkpoint (has ``config.json``)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint or bundle {path} does not exist")
    if (path / "config.json").is_file():
        return None
    found = {k: path / k for k in COMPONENTS if (path / k).is_dir()}
    if not set(found) - {"verifier"}:
        raise FileNotFoundError(f"{path} is neither a checkpoint (config.json) nor a bundle with "
                                f"{', '.join(c + '/' for c in COMPONENTS)}")
    return CheckpointBundle(**found)


def resolve_bundle(policy: str | Path | None = None, action_only: str | Path | None = None,
                   world_model: str | Path | None = None, verifier: str | Path | None = None) -> CheckpointBundle:
    """The checkpoints to use: ``policy`` is a trajectory-guided checkpoint or a whole bundle; ``action_only``
    and ``world_model`` are single checkpoints. Explicit paths win; without ``policy`` every component comes
    from the shipped bundle unless given, so ``--world-model DIR`` alone keeps the shipped policies."""
    if policy is None:
        base = read_bundle(shipped_bundle())
    else:
        base = read_bundle(policy) or CheckpointBundle(policy_traj=Path(policy))
    return CheckpointBundle(base.policy_traj, Path(action_only) if action_only else base.policy_action_only,
                            Path(world_model) if world_model else base.world_model,
                            Path(verifier) if verifier else base.verifier)
