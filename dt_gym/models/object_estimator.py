"""An object-state estimator on a trajectory-guided policy's frozen camera features.

Not part of DreamTrajectory. The state-ceiling study found that the image policy's demos suffice once the object
positions are known, and the perception probe that its features hold those positions; this model reads them out:
an MLP from the flattened features of both views (:func:`camera_features`: each view's ``(16, C)`` grid tokens and
``(C,)`` spatial-softmax summary, concatenated in ``embodiment.image_keys`` order) to a task's object entries of
``ArxLiftEnv.privileged_state()`` (metres / unit vectors in the true base frame). No proprioception: it cannot lean
on where the robot's own motion put the arm. Inputs and outputs are standardized with training statistics that
travel in the checkpoint (``normalizer.features_*`` / ``normalizer.target_*``).

The features belong to one encoder: the config's ``encoder_sha256`` is the digest of the policy
weights they were fitted on, and :class:`dt_gym.modular_policy.ModularCameraPolicy` refuses another encoder.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dt_gym.checkpoint import PretrainedModel
from dt_gym.config_checks import check_numbers
from dt_gym.embodiment import get_embodiment
from dt_gym.models.encoders import MLP
from dt_gym.normalize import Normalizer

__all__ = ["ObjectEstimatorConfig", "ObjectEstimator", "camera_features", "feature_rows", "file_sha256"]


def camera_features(policy_model, batch: dict) -> dict[str, np.ndarray]:
    """``{view: (B, H, W, 3) uint8, "state": (B, S)}`` -> ``{view: (B, g*g*C + C)}`` float32: the policy's frozen
    image encoder's grid tokens (flattened) and spatial-softmax summary of each view (the images must have the
    policy's ``config.image_size``)."""
    from dt_gym.models.policy_inputs import check_observation

    views = policy_model.embodiment.image_keys
    checked = {**{k: batch[k] for k in (*views, "state")}, "instruction": [""] * len(batch["state"])}
    _, inputs = check_observation(checked, policy_model.embodiment, policy_model.config.image_size)
    out = {}
    with torch.no_grad():
        for k in views:
            enc = policy_model.image_encoder if policy_model.config.share_image_encoder \
                else policy_model.image_encoders[k]
            tokens, pooled = enc(inputs[k])
            out[k] = torch.cat([tokens.flatten(1), pooled], 1).numpy()
    return out


def feature_rows(policy_model, obs) -> np.ndarray:
    """One observation (unbatched) or ``B`` of them -> ``(B, F)`` float32: :func:`camera_features` of every view,
    concatenated in ``embodiment.image_keys`` order (the estimator's input row)."""
    views = policy_model.embodiment.image_keys
    missing = [k for k in (*views, "state") if k not in obs]
    if missing:
        raise ValueError(f"camera features: the observation lacks {missing} (has {sorted(obs)})")
    batch = {k: np.asarray(obs[k]) for k in (*views, "state")}
    if batch["state"].ndim == 1:
        batch = {k: v[None] for k, v in batch.items()}
    return np.concatenate(list(camera_features(policy_model, batch).values()), 1)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file (a checkpoint's ``model.safetensors``: which encoder features came from)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class ObjectEstimatorConfig:
    """Shape of an :class:`ObjectEstimator`.

    Attributes:
        feature_dim: width of one feature row (both views' :func:`camera_features`, concatenated).
        outputs: the ``privileged_state()`` entries it estimates, by name (``PRIVILEGED_NAMES``), in order.
        task: the ARX LIFT task whose frames it was fitted on.
        hidden / depth: the MLP's hidden width and layers.
        embodiment: the robot whose cameras give the features.
        encoder_sha256: SHA-256 of the policy ``model.safetensors`` whose encoder gave the features ("" unknown).
    """

    feature_dim: int = 4352
    outputs: tuple[str, ...] = ("fruit_x", "fruit_y", "fruit_z", "bowl_x", "bowl_y", "bowl_z")
    task: str = "pick_place"
    hidden: int = 256
    depth: int = 2
    embodiment: str = "arx_lift_analogue"
    encoder_sha256: str = ""

    def __post_init__(self):
        check_numbers(self)
        self.outputs = tuple(self.outputs)
        for k in ("feature_dim", "hidden", "depth"):
            if getattr(self, k) < 1:
                raise ValueError(f"ObjectEstimatorConfig.{k} must be >= 1, got {getattr(self, k)}")
        if not isinstance(self.encoder_sha256, str):
            raise ValueError(f"ObjectEstimatorConfig.encoder_sha256 must be a hex string, got {self.encoder_sha256!r}")
        if not self.outputs or len(set(self.outputs)) != len(self.outputs):
            raise ValueError(f"ObjectEstimatorConfig.outputs must be distinct names, got {self.outputs}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["outputs"] = list(self.outputs)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ObjectEstimatorConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"ObjectEstimatorConfig.from_dict: unknown fields {sorted(unknown)}")
        return cls(**d)


class ObjectEstimator(PretrainedModel, nn.Module):
    """``(B, feature_dim)`` camera features -> ``(B, len(outputs))`` object state (target units).

    Args:
        config: the shape.
        stats: ``{"features": {"mean", "std"}, "target": {"mean", "std"}}`` training statistics.
        provenance: what it was fitted on (frames, seeds, held-out error), saved as the checkpoint's ``extra``.
    """

    checkpoint_kind = "object_estimator"
    config_class = ObjectEstimatorConfig

    def __init__(self, config: ObjectEstimatorConfig, stats: dict, embodiment=None, provenance: dict | None = None):
        nn.Module.__init__(self)
        self.config = config
        self.embodiment = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        self.normalizer = Normalizer(stats)
        dims = (self.normalizer.dim("features"), self.normalizer.dim("target"))
        if dims != (config.feature_dim, len(config.outputs)):
            raise ValueError(f"ObjectEstimator: statistics have {dims} (features, target) dims, the config says "
                             f"({config.feature_dim}, {len(config.outputs)})")
        self.provenance = dict(provenance or {})
        self.net = MLP(config.feature_dim, config.hidden, len(config.outputs), depth=config.depth)
        self.eval()

    def _checkpoint_extra(self) -> dict:
        # a loaded estimator keeps the provenance it was saved with (from_pretrained sets checkpoint_extra)
        return self.provenance or dict(getattr(self, "checkpoint_extra", {}))

    @classmethod
    def _from_checkpoint(cls, config, stats: dict, embodiment, **kwargs):
        return cls(config, stats, embodiment)

    @classmethod
    def from_arrays(cls, arrays: dict, config: ObjectEstimatorConfig, provenance: dict | None = None
                    ) -> ObjectEstimator:
        """From a regressor fit's arrays: ``x_mean/x_std/y_mean/y_std`` and the net's weights as ``net.*``
        (:func:`dt_gym.experiments.modular_policy.fit_estimator`)."""
        stats = {"features": {"mean": arrays["x_mean"].tolist(), "std": arrays["x_std"].tolist()},
                 "target": {"mean": arrays["y_mean"].tolist(), "std": arrays["y_std"].tolist()}}
        model = cls(config, stats, provenance=provenance)
        model.net.load_state_dict({k[4:]: torch.from_numpy(np.asarray(v)) for k, v in arrays.items()
                                   if k.startswith("net.")})
        return model

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if features.ndim != 2 or features.shape[1] != self.config.feature_dim:
            raise ValueError(f"ObjectEstimator: features must be (B, {self.config.feature_dim}), got "
                             f"{tuple(features.shape)}")
        out = self.net(self.normalizer.normalize("features", features.float()))
        return self.normalizer.unnormalize("target", out)

    @torch.no_grad()
    def estimate(self, features) -> np.ndarray:
        """``(F,)`` or ``(B, F)`` features (array or tensor) -> ``(B, len(outputs))`` float32; NaN refused."""
        x = torch.as_tensor(np.asarray(features, np.float32))
        x = x[None] if x.ndim == 1 else x
        if not torch.isfinite(x).all():
            raise ValueError("ObjectEstimator.estimate: features contain NaN or inf")
        return self(x).numpy()
