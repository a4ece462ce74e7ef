"""Build the ablation variants from checkpoints (shared by ``dt-gym eval``, the demo and the experiments).

A checkpoint *bundle* is a directory with ``policy_traj/``, ``policy_action_only/`` and ``world_model/``
checkpoints (what ``dt-gym reproduce`` writes and what ships in ``dt_gym/assets/checkpoints/arx_lift``).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from dt_gym.refine import RefinerConfig

__all__ = ["Checkpoints", "shipped_bundle", "resolve_checkpoints", "build_variant"]


@dataclass
class Checkpoints:
    policy_traj: Path | None
    policy_action_only: Path | None
    world_model: Path | None


def shipped_bundle(name: str = "arx_lift") -> Path:
    """The checkpoints shipped inside the package (``dt_gym/assets/checkpoints/<name>``)."""
    path = Path(str(resources.files("dt_gym.assets") / "checkpoints" / name))
    if not path.is_dir():
        raise FileNotFoundError(f"no shipped checkpoint bundle {name!r} at {path} (run `dt-gym reproduce`)")
    return path


def _bundle(path: Path) -> Checkpoints | None:
    if (path / "config.json").is_file():
        return None
    found = {k: path / k for k in ("policy_traj", "policy_action_only", "world_model") if (path / k).is_dir()}
    if not found:
        raise FileNotFoundError(f"{path} is neither a checkpoint (config.json) nor a bundle with policy_traj/, "
                                f"policy_action_only/, world_model/")
    return Checkpoints(found.get("policy_traj"), found.get("policy_action_only"), found.get("world_model"))


def resolve_checkpoints(policy: str | Path | None, action_only: str | Path | None = None,
                        world_model: str | Path | None = None) -> Checkpoints:
    """Explicit paths win; ``policy`` may also be a bundle; nothing given means the shipped bundle."""
    base = Checkpoints(None, None, None)
    if policy is None and action_only is None and world_model is None:
        base = _bundle(shipped_bundle())
    elif policy is not None:
        b = _bundle(Path(policy))
        base = b if b is not None else Checkpoints(Path(policy), None, None)
    return Checkpoints(base.policy_traj, Path(action_only) if action_only else base.policy_action_only,
                       Path(world_model) if world_model else base.world_model)


def build_variant(variant: str, ckpt: Checkpoints, execute: int = 8, num_candidates: int = 30,
                  sigma: float = 0.05, seed: int = 0, **refiner_overrides):
    """A :class:`dt_gym.policy.DreamTrajectoryPolicy` for one ablation variant.

    ``action_only``: the action-only checkpoint, no refiner. ``traj``: the trajectory-guided checkpoint, no
    refiner. ``dt``: trajectory-guided + world-model refiner. ``random`` / ``oracle``: trajectory-guided with
    the random-candidate or oracle selection (same candidate set as ``dt``).
    """
    from dt_gym.policy import DreamTrajectoryPolicy

    def need(path, what):
        if path is None:
            raise FileNotFoundError(f"variant {variant!r} needs a {what} checkpoint")
        return path

    rc = dict(num_candidates=num_candidates, sigma=sigma, seed=seed, **refiner_overrides)
    if variant == "action_only":
        return DreamTrajectoryPolicy.from_pretrained(need(ckpt.policy_action_only, "action-only policy"),
                                                     refiner=RefinerConfig(selection="original"), execute=execute,
                                                     seed=seed)
    if variant == "traj":
        return DreamTrajectoryPolicy.from_pretrained(need(ckpt.policy_traj, "trajectory-guided policy"),
                                                     refiner=RefinerConfig(selection="original"), execute=execute,
                                                     seed=seed)
    if variant == "dt":
        return DreamTrajectoryPolicy.from_pretrained(need(ckpt.policy_traj, "trajectory-guided policy"),
                                                     need(ckpt.world_model, "world model"),
                                                     refiner=RefinerConfig(selection="world_model", **rc),
                                                     execute=execute, seed=seed)
    if variant in ("random", "oracle"):
        return DreamTrajectoryPolicy.from_pretrained(need(ckpt.policy_traj, "trajectory-guided policy"),
                                                     refiner=RefinerConfig(selection=variant, **rc),
                                                     execute=execute, seed=seed)
    raise ValueError(f"unknown variant {variant!r}")
