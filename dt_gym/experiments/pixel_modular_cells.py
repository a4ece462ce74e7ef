"""Names of a ``dt-gym exp pixel-modular`` run's cells and models, the digests that say which models an evaluation
ran, and the estimate-error measure its rollouts log (:mod:`dt_gym.experiments.pixel_modular`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["position_triples", "position_error", "model_digests", "estimator_key", "suffix", "control_tag"]


def position_triples(names) -> list[tuple[int, int, int]]:
    """Indices of the object positions among privileged entry ``names``: each ``<obj>_x, <obj>_y, <obj>_z`` run
    (PickCube: the cube; ARX: fruit, bowl, handle)."""
    names = list(names)
    return [(i, i + 1, i + 2) for i, n in enumerate(names[:-2]) if n.endswith("_x")
            and names[i + 1] == n[:-2] + "_y" and names[i + 2] == n[:-2] + "_z"]


def position_error(estimate: np.ndarray, truth: np.ndarray, triples) -> float:
    """The worst object's position error (target units, metres here) of an estimate: with one object (PickCube's
    cube) its error, with several (ARX) the one the policy is most wrong about."""
    return max(float(np.linalg.norm(estimate[list(t)] - truth[list(t)])) for t in triples)


def model_digests(models: Path, estimators: list[str] | None, state_policy: str = "state_policy") -> dict[str, str]:
    """SHA-256 of the state policy's weights (``models/<state_policy>``) and of the named estimators'
    (``models/<name>``; one: key ``estimator``, several: ``estimators``, a list): which models an evaluation ran."""
    from dt_gym.models.object_estimator import file_sha256

    out = {"state_policy": file_sha256(models / state_policy / "model.safetensors")}
    if estimators:
        digests = [file_sha256(models / e / "model.safetensors") for e in estimators]
        out.update({"estimator": digests[0]} if len(digests) == 1 else {"estimators": digests})
    return out


def estimator_key(r: int, fit: int, fits: int) -> str:
    """Cell (and ``models/``) name of round ``r``'s estimator ``fit`` in an ensemble of ``fits``. Round 0's fits
    depend on nothing but their seed; later rounds on the ensemble that recorded their frames (``_x<fits>``)."""
    return f"estimator_{r}" + (suffix(fits) if r else "") + (f"_fit{fit}" if fit else "")


def suffix(fits: int) -> str:
    """The ensemble-size part of a cell name (none for one estimator: the cells of stores before ensembles)."""
    return f"_x{fits}" if fits > 1 else ""


def control_tag(r: int, episodes: int, label_every: int, beta: float, labels: str = "chunk") -> str:
    """The name part of the state policy after ``r`` DAgger rounds (``""`` for none: the cells of stores before
    them); it holds the rounds' settings, so rounds with other settings never share a cell."""
    return f"_c{r}_n{episodes}_e{label_every}_b{beta:g}" + ("" if labels == "chunk" else f"_{labels}") if r else ""
