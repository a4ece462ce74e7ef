"""Checkpoint directories: ``config.json`` + ``model.safetensors`` + ``stats.json`` (Hugging Face style).

``config.json`` holds ``{"schema_version", "kind", "config", "embodiment", "extra"}``. The weights file holds every
parameter and buffer, normalization statistics included; ``stats.json`` repeats the statistics for humans. A
loader checks the kind, the schema version and the embodiment layout before touching the weights, and reports
shape mismatches by tensor name instead of PyTorch's long dump.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

__all__ = ["SCHEMA_VERSION", "CheckpointError", "save_checkpoint", "read_checkpoint_config", "load_state_dict"]

SCHEMA_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint directory is missing files, is of another kind or version, or does not fit the model."""


def save_checkpoint(directory: str | Path, kind: str, config: dict, embodiment: dict, state_dict: dict,
                    stats: dict | None = None, extra: dict | None = None) -> Path:
    """Write a checkpoint directory (created if needed) and return its path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    meta = {"schema_version": SCHEMA_VERSION, "kind": kind, "config": config, "embodiment": embodiment,
            "extra": extra or {}}
    (d / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    save_file(tensors, str(d / "model.safetensors"), metadata={"kind": kind, "schema_version": str(SCHEMA_VERSION)})
    (d / "stats.json").write_text(json.dumps(stats or {}, indent=2))
    return d


def read_checkpoint_config(directory: str | Path, kind: str) -> dict:
    """Read and check ``config.json`` of a checkpoint of ``kind``; raises :class:`CheckpointError`."""
    d = Path(directory)
    missing = [f for f in ("config.json", "model.safetensors") if not (d / f).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {d} is missing {missing} (expected a directory written by "
                              f"save_pretrained)")
    try:
        meta = json.loads((d / "config.json").read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {d}/config.json is not valid JSON: {e}") from None
    if meta.get("kind") != kind:
        raise CheckpointError(f"checkpoint {d} holds a {meta.get('kind')!r}, not a {kind!r}")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(f"checkpoint {d} has schema version {meta.get('schema_version')}, this dt_gym reads "
                              f"version {SCHEMA_VERSION}")
    return meta


def load_state_dict(directory: str | Path, module: torch.nn.Module) -> None:
    """Load ``model.safetensors`` into ``module`` strictly, with a readable error on any mismatch."""
    path = Path(directory) / "model.safetensors"
    sd = load_file(str(path))
    own = module.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    shapes = [f"{k}: checkpoint {tuple(sd[k].shape)} vs model {tuple(own[k].shape)}"
              for k in sorted(set(sd) & set(own)) if sd[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append("shape mismatch: " + "; ".join(shapes[:8]))
        if missing:
            parts.append(f"missing tensors: {missing[:8]}")
        if unexpected:
            parts.append(f"unexpected tensors: {unexpected[:8]}")
        raise CheckpointError(f"checkpoint {path} does not fit the model built from its config ({' | '.join(parts)})")
    module.load_state_dict(sd, strict=True)
