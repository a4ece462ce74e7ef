"""Checkpoint directories: ``config.json`` + ``model.safetensors`` + ``stats.json`` (Hugging Face style), and the
one loader every model uses (:class:`PretrainedModel`).

``config.json`` holds ``{"schema_version", "kind", "config", "embodiment", "extra"}``. ``model.safetensors`` holds
every parameter and buffer, the normalization statistics included (the ``normalizer.<name>_mean`` /
``normalizer.<name>_std`` buffers): it is the single source of truth. ``stats.json`` is a copy of the statistics
for humans; nothing reads it. A loader checks the kind, the schema version (migrating older versions) and the
embodiment layout before touching the weights, and reports shape mismatches by tensor name instead of PyTorch's
long dump. Every problem with a checkpoint directory raises :class:`CheckpointError` naming the directory, the
file and what is wrong.

Schema versions: 1 stored the world model's ``image_size`` as one int; 2 stores ``[height, width]`` for every
model. Version-1 checkpoints (the first shipped ones) load through :func:`migrate`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from dt_gym.embodiment import get_embodiment, resolve_embodiment
from dt_gym.safe_io import atomic_path, atomic_write_text

__all__ = ["SCHEMA_VERSION", "WEIGHT_DTYPES", "CheckpointError", "PretrainedModel", "save_checkpoint",
           "read_checkpoint_config", "read_stats", "load_state_dict", "migrate", "read_composite_meta"]

SCHEMA_VERSION = 2
_REQUIRED_KEYS = ("kind", "config", "embodiment")


class CheckpointError(ValueError):
    """A checkpoint directory is missing files, is damaged, is of another kind or version, or does not fit."""


WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def save_checkpoint(directory: str | Path, kind: str, config: dict, embodiment: dict, state_dict: dict,
                    stats: dict | None = None, extra: dict | None = None, weights_dtype: str = "float32",
                    parameters: set[str] | None = None) -> Path:
    """Write a checkpoint directory (created if needed) and return its path.

    Each file is written atomically (:mod:`dt_gym.safe_io`: a temporary file, fsync, rename), the weights last: a
    kill or a full disk during the save leaves the previous checkpoint's files whole, never a truncated one.
    ``weights_dtype`` ("float16", "bfloat16") stores the floating tensors named in ``parameters`` (default: all)
    at that precision, half the bytes; buffers such as normalization statistics stay float32 if left out of
    ``parameters``. Loading casts them back to the model's dtype (``load_state_dict`` copies), so a half-stored
    model computes in float32 with rounded weights: evaluate the stored model, not the one before the save."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise CheckpointError(f"cannot save a checkpoint to {d}: it is a file, not a directory")
    if weights_dtype not in WEIGHT_DTYPES:
        raise ValueError(f"weights_dtype must be one of {', '.join(WEIGHT_DTYPES)}, got {weights_dtype!r}")
    d.mkdir(parents=True, exist_ok=True)
    meta = {"schema_version": SCHEMA_VERSION, "kind": kind, "config": config, "embodiment": embodiment,
            "extra": extra or {}}
    dtype = WEIGHT_DTYPES[weights_dtype]
    if dtype is not torch.float32:
        meta["weights_dtype"] = weights_dtype
    tensors = {k: v.detach().cpu().to(dtype if v.is_floating_point() and (parameters is None or k in parameters)
                                      else v.dtype).contiguous() for k, v in state_dict.items()}
    atomic_write_text(d / "stats.json", json.dumps(stats or {}, indent=2))
    atomic_write_text(d / "config.json", json.dumps(meta, indent=2, sort_keys=True))
    with atomic_path(d / "model.safetensors") as tmp:
        save_file(tensors, str(tmp), metadata={"kind": kind, "schema_version": str(SCHEMA_VERSION)})
    return d


def migrate(meta: dict) -> dict:
    """Bring a ``config.json`` of an older schema version to :data:`SCHEMA_VERSION` (returns a new dict)."""
    meta = json.loads(json.dumps(meta))
    version = meta.get("schema_version")
    if version == 1:
        size = meta["config"].get("image_size")
        if isinstance(size, int):
            meta["config"]["image_size"] = [size, size]
        meta["schema_version"] = version = 2
    if version != SCHEMA_VERSION:
        raise CheckpointError(f"schema version {version!r} is not one this dt_gym reads (1..{SCHEMA_VERSION}; "
                              f"a checkpoint from a newer dt_gym?)")
    return meta


def read_checkpoint_config(directory: str | Path, kind: str) -> dict:
    """Read, check and migrate ``config.json`` of a checkpoint of ``kind``; raises :class:`CheckpointError`."""
    d = Path(directory)
    if not d.is_dir():
        raise CheckpointError(f"checkpoint {d} is missing: no such directory (expected a directory written by "
                              f"save_pretrained)")
    missing = [f for f in ("config.json", "model.safetensors") if not (d / f).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {d} is missing {missing} (expected a directory written by "
                              f"save_pretrained)")
    try:
        meta = json.loads((d / "config.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint {d}/config.json is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {d}/config.json must hold a JSON object, got a {type(meta).__name__}")
    absent = [k for k in _REQUIRED_KEYS if k not in meta]
    if absent:
        raise CheckpointError(f"checkpoint {d}/config.json lacks the entries {absent} (has {sorted(meta)})")
    if meta["kind"] != kind:
        raise CheckpointError(f"checkpoint {d} holds a {meta['kind']!r}, not a {kind!r}")
    for key in ("config", "embodiment"):
        if not isinstance(meta[key], dict):
            raise CheckpointError(f"checkpoint {d}/config.json: {key!r} must be a JSON object, got "
                                  f"{type(meta[key]).__name__}")
    try:
        return migrate(meta)
    except CheckpointError as e:
        raise CheckpointError(f"checkpoint {d}/config.json: {e}") from None


def read_composite_meta(directory: str | Path, filename: str, kind: str, required: tuple[str, ...],
                        what: str, writer: str) -> tuple[dict, Path]:
    """``(meta, path)`` of a composite policy's JSON index (``directory/filename``: a ``ModularCameraPolicy``'s
    ``modular.json``, a ``PixelModularPolicy``'s ``pixel_modular.json``); :class:`CheckpointError` naming the file
    when it is absent, not JSON, of another ``kind`` or lacks one of ``required``. ``what`` names the policy in the
    messages, ``writer`` the method that writes such a directory."""
    d = Path(directory)
    path = d / filename
    if not path.is_file():
        raise CheckpointError(f"{what} {d}: no {filename} (expected a directory written by {writer})")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{what} {path} is not valid JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        raise CheckpointError(f"{what} {path}: kind must be {kind!r}")
    absent = [k for k in required if k not in meta]
    if absent:
        raise CheckpointError(f"{what} {path} lacks the entries {absent}")
    return meta, path


def _open_weights(path: Path):
    try:
        return safe_open(str(path), framework="pt")
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"checkpoint weights {path} cannot be read ({e}); the file is damaged or not a "
                              f"safetensors file: re-save or re-download the checkpoint") from None


def read_stats(directory: str | Path, prefix: str = "normalizer.") -> dict[str, dict[str, list[float]]]:
    """The normalization statistics ``{name: {"mean", "std"}}`` stored as ``<prefix><name>_mean/_std`` buffers
    in ``model.safetensors`` (the source of truth; ``stats.json`` is only a readable copy)."""
    path = Path(directory) / "model.safetensors"
    stats: dict = {}
    with _open_weights(path) as f:
        for key in f.keys():
            if key.startswith(prefix) and key.endswith(("_mean", "_std")):
                name, _, which = key[len(prefix):].rpartition("_")
                stats.setdefault(name, {})[which] = f.get_tensor(key).tolist()
    broken = sorted(n for n, s in stats.items() if set(s) != {"mean", "std"})
    if broken:
        raise CheckpointError(f"checkpoint weights {path}: statistics {broken} lack their mean or std buffer")
    return stats


def load_state_dict(directory: str | Path, module: torch.nn.Module, migrate=None, meta: dict | None = None) -> None:
    """Load ``model.safetensors`` into ``module`` strictly, with a readable error on any mismatch; ``migrate``
    (``(state_dict, meta) -> state_dict``) renames the tensors of older layouts first."""
    path = Path(directory) / "model.safetensors"
    try:
        sd = load_file(str(path))
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"checkpoint weights {path} cannot be read ({e}); the file is damaged or not a "
                              f"safetensors file: re-save or re-download the checkpoint") from None
    if migrate is not None:
        sd = migrate(sd, meta or {})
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


class PretrainedModel:
    """``save_pretrained`` / ``from_pretrained`` / ``load_weights`` for an ``nn.Module`` with ``config``,
    ``embodiment`` and a ``normalizer`` (mixed into the policy and every world model).

    Subclasses set :attr:`checkpoint_kind` and :attr:`config_class` and implement :meth:`_from_checkpoint`.
    :attr:`compatible_fields` names the config fields :meth:`load_weights` requires to match (``None``: all of
    them); a field it does not list may differ as long as the tensor shapes agree.
    """

    checkpoint_kind: ClassVar[str] = ""
    config_class: ClassVar[type] = object
    compatible_fields: ClassVar[tuple[str, ...] | None] = None

    def _checkpoint_extra(self) -> dict:
        return {}

    @staticmethod
    def _migrate_config(config: dict) -> dict:
        """Fill in config fields that older checkpoints lack with the values they were trained with (identity
        unless a subclass knows some; a new field's dataclass default is for new models)."""
        return config

    @staticmethod
    def _migrate_state_dict(state_dict: dict, meta: dict) -> dict:
        """Rename tensors saved by older layouts of the model (identity unless a subclass knows some)."""
        return state_dict

    def save_pretrained(self, directory: str | Path, weights_dtype: str | None = None) -> Path:
        """Write ``config.json`` (config + embodiment layout + schema version), ``model.safetensors`` (weights and
        normalization statistics) and ``stats.json`` (a readable copy of the statistics) to ``directory``.
        ``weights_dtype="float16"`` stores the parameters at half precision (the statistics stay float32; see
        :func:`save_checkpoint`); ``None``: the precision it was loaded at (float32 for a new model)."""
        dtype = weights_dtype or getattr(self, "stored_weights_dtype", "float32")
        return save_checkpoint(directory, self.checkpoint_kind, self.config.to_dict(), self.embodiment.to_json(),
                               self.state_dict(), stats=self.normalizer.stats_dict(), extra=self._checkpoint_extra(),
                               weights_dtype=dtype, parameters={k for k, _ in self.named_parameters()})

    @classmethod
    def _from_checkpoint(cls, config, stats: dict, embodiment, **kwargs: Any):
        """Build an untrained model of the checkpoint's architecture (weights are loaded afterwards)."""
        raise NotImplementedError

    @classmethod
    def _read(cls, directory: str | Path, embodiment=None):
        """``(meta, config, embodiment)`` of a checkpoint, the embodiment checked against its stored layout."""
        meta = read_checkpoint_config(directory, cls.checkpoint_kind)
        try:
            config = cls.config_class.from_dict(cls._migrate_config(dict(meta["config"])))
        except (TypeError, ValueError, KeyError) as e:
            raise CheckpointError(f"checkpoint {directory}/config.json has an invalid config: {e}") from None
        emb = get_embodiment(embodiment) if isinstance(embodiment, str) else embodiment
        if emb is None:  # the checkpoint describes its robot (a whole embodiment), or names a shipped one
            try:
                emb = resolve_embodiment(meta["embodiment"], config.embodiment)
            except (ValueError, KeyError) as e:
                raise CheckpointError(f"checkpoint {directory}/config.json: embodiment: {e}") from None
        emb.check_same(meta["embodiment"], what=f"checkpoint {directory}")  # the whole robot, not only its layout
        if emb.name != getattr(config, "embodiment", emb.name):
            raise CheckpointError(f"checkpoint {directory}/config.json: its config names embodiment "
                                  f"{config.embodiment!r} but it stores {emb.name!r}")
        return meta, config, emb

    @classmethod
    def from_pretrained(cls, directory: str | Path, embodiment=None, map_location: str | torch.device = "cpu",
                        **kwargs: Any):
        """Load a checkpoint written by :meth:`save_pretrained`.

        Args:
            directory: the checkpoint directory.
            embodiment: the embodiment (or its name) the caller will run on; a checkpoint made for another
                action/state layout raises :class:`dt_gym.embodiment.EmbodimentMismatchError`. ``None`` trusts the
                checkpoint's embodiment name.
            map_location: device of the returned model.
            **kwargs: passed to the model's constructor (e.g. the policy's ``text_encoder``).
        """
        meta, config, emb = cls._read(directory, embodiment)
        try:
            model = cls._from_checkpoint(config, read_stats(directory), emb, **kwargs)
        except CheckpointError as e:
            raise CheckpointError(f"checkpoint {directory}: {e}") from None
        load_state_dict(directory, model, model._migrate_state_dict, meta)
        model.checkpoint_extra = dict(meta.get("extra") or {})  # measurements saved with it (e.g. held-out error)
        model.stored_weights_dtype = meta.get("weights_dtype", "float32")  # a re-save keeps it
        return model.to(map_location)

    def load_weights(self, directory: str | Path) -> None:
        """Load a checkpoint's weights and statistics into this model; raises :class:`CheckpointError` naming the
        differing config fields, or ``EmbodimentMismatchError``, if the checkpoint was made for another model."""
        meta, theirs, _ = type(self)._read(directory, self.embodiment)
        mine, other = self.config.to_dict(), theirs.to_dict()
        fields = self.compatible_fields if self.compatible_fields is not None else tuple(mine)
        diffs = _config_diffs({k: mine[k] for k in fields}, other)
        if diffs:
            raise CheckpointError(f"checkpoint {directory} was made for another model: " + "; ".join(
                f"{k}: checkpoint {_short(b)}, model {_short(a)}" for k, b, a in diffs))
        load_state_dict(directory, self, self._migrate_state_dict, meta)


def _config_diffs(mine: dict, other: dict, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted field name, checkpoint value, model value)`` of every differing (nested) config field."""
    out = []
    for k, a in mine.items():
        b = other.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diffs(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append((prefix + k, b, a))
    return out


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."
