"""An object-state estimator from camera pixels, trained from scratch: views -> an env's privileged object state.

Not part of DreamTrajectory. :class:`~dt_gym.models.object_estimator.ObjectEstimator` reads a trajectory-guided
policy's frozen features; this one owns its encoder, so a user's env needs no DT checkpoint to get a camera
policy (:class:`~dt_gym.pixel_modular_policy.PixelModularPolicy`): one small GroupNorm CNN per view
(:class:`~dt_gym.models.encoders.ImageEncoder`: a token grid and spatial-softmax keypoints, which carry *where*
things are) and an MLP to the named outputs of the env's ``privileged_state()`` (e.g. PickCube's cube position in
the base frame and ``cos / sin`` of four times its yaw). No proprioception: it cannot lean on where the robot's own
motion put the arm. Targets are standardized with training statistics that travel in the checkpoint
(``normalizer.target_*``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn

from dt_gym.checkpoint import PretrainedModel
from dt_gym.config_checks import check_numbers
from dt_gym.embodiment import get_embodiment
from dt_gym.models.encoders import MLP, ImageEncoder, ImageEncoderConfig, image_hw, resize_images
from dt_gym.normalize import Normalizer

__all__ = ["PixelEstimatorConfig", "PixelObjectEstimator", "view_batch"]


@dataclass
class PixelEstimatorConfig:
    """Shape of a :class:`PixelObjectEstimator`.

    Attributes:
        outputs: the ``privileged_state()`` entries it estimates, by name, in order.
        image_keys: the camera views it reads (the embodiment's ``image_keys`` or a subset).
        image_size: ``(H, W)`` (or one int) the views are resized to.
        channels / num_keypoints / token_grid / feature_dim: each view's :class:`ImageEncoder`.
        hidden / depth: the MLP head.
        embodiment: the robot whose cameras it reads.
    """

    outputs: tuple[str, ...] = ("cube_x", "cube_y", "cube_z", "cube_cos4yaw", "cube_sin4yaw")
    image_keys: tuple[str, ...] = ("base_camera",)
    image_size: tuple[int, int] = (64, 64)
    channels: tuple[int, ...] = (32, 64, 96, 128)
    num_keypoints: int = 32
    token_grid: int = 4
    feature_dim: int = 64
    hidden: int = 256
    depth: int = 2
    embodiment: str = "panda_ee_delta"

    def __post_init__(self):
        check_numbers(self)
        self.outputs, self.image_keys, self.channels = tuple(self.outputs), tuple(self.image_keys), tuple(self.channels)
        self.image_size = image_hw(self.image_size, "PixelEstimatorConfig.image_size")
        for k in ("num_keypoints", "token_grid", "feature_dim", "hidden", "depth"):
            if getattr(self, k) < 1:
                raise ValueError(f"PixelEstimatorConfig.{k} must be >= 1, got {getattr(self, k)}")
        for k in ("outputs", "image_keys"):
            v = getattr(self, k)
            if not v or len(set(v)) != len(v):
                raise ValueError(f"PixelEstimatorConfig.{k} must be distinct names, got {v}")

    def encoder_config(self) -> ImageEncoderConfig:
        return ImageEncoderConfig(channels=self.channels, out_dim=self.feature_dim, token_grid=self.token_grid,
                                  num_keypoints=self.num_keypoints)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("outputs", "image_keys", "image_size", "channels"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PixelEstimatorConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"PixelEstimatorConfig.from_dict: unknown fields {sorted(unknown)}")
        return cls(**d)


def view_batch(obs: Mapping, image_keys, size: tuple[int, int]) -> dict[str, torch.Tensor]:
    """One observation (unbatched ``(H, W, 3)`` views) or a batch -> ``{view: (B, h, w, 3) uint8}`` at ``size``
    (area interpolation for another camera size). ``ValueError`` naming a missing view or a bad shape / dtype."""
    missing = [k for k in image_keys if k not in obs]
    if missing:
        raise ValueError(f"pixel estimator: the observation lacks the views {missing} (has {sorted(obs)})")
    out = {}
    for k in image_keys:
        img = np.asarray(obs[k])
        if img.dtype != np.uint8 or img.ndim not in (3, 4) or img.shape[-1] != 3:
            raise ValueError(f"pixel estimator: view {k!r} must be (H, W, 3) or (B, H, W, 3) uint8, got "
                             f"{img.shape} {img.dtype}")
        x = torch.from_numpy(np.ascontiguousarray(img.reshape(-1, *img.shape[-3:])))
        out[k] = x if tuple(x.shape[1:3]) == tuple(size) else resize_images(x, size)
    return out


class PixelObjectEstimator(PretrainedModel, nn.Module):
    """``{view: (B, H, W, 3) uint8}`` -> ``(B, len(outputs))`` object state (target units, e.g. metres in the base
    frame).

    Args:
        config: the shape.
        stats: ``{"target": {"mean", "std"}}`` training statistics of the targets.
        embodiment: the robot (default: ``config.embodiment``'s; a user's robot is passed as the object).
        provenance: what it was fitted on (frames, seeds, validation error), saved as the checkpoint's ``extra``.
    """

    checkpoint_kind = "pixel_object_estimator"
    config_class = PixelEstimatorConfig

    def __init__(self, config: PixelEstimatorConfig, stats: dict, embodiment=None, provenance: dict | None = None):
        nn.Module.__init__(self)
        self.config = config
        self.embodiment = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        unknown = [k for k in config.image_keys if k not in self.embodiment.image_keys]
        if unknown:
            raise ValueError(f"PixelObjectEstimator: views {unknown} are not cameras of {self.embodiment.name!r} "
                             f"({list(self.embodiment.image_keys)})")
        self.normalizer = Normalizer(stats)
        if self.normalizer.dim("target") != len(config.outputs):
            raise ValueError(f"PixelObjectEstimator: target statistics have {self.normalizer.dim('target')} dims, "
                             f"the config names {len(config.outputs)} outputs")
        self.provenance = dict(provenance or {})
        self.encoders = nn.ModuleDict({k: ImageEncoder(config.encoder_config()) for k in config.image_keys})
        per_view = (config.token_grid ** 2 + 1) * config.feature_dim
        self.head = MLP(per_view * len(config.image_keys), config.hidden, len(config.outputs), depth=config.depth)
        self.eval()

    def _checkpoint_extra(self) -> dict:
        return self.provenance or dict(getattr(self, "checkpoint_extra", {}))

    @classmethod
    def _from_checkpoint(cls, config, stats: dict, embodiment, **kwargs):
        return cls(config, stats, embodiment)

    def forward(self, views: Mapping[str, torch.Tensor], normalized: bool = False) -> torch.Tensor:
        """``{view: (B, H, W, 3) uint8}`` at ``config.image_size`` -> ``(B, P)`` (standardized if ``normalized``)."""
        feats = []
        for k in self.config.image_keys:
            tokens, pooled = self.encoders[k](views[k])
            feats += [tokens.flatten(1), pooled]
        out = self.head(torch.cat(feats, 1))
        return out if normalized else self.normalizer.unnormalize("target", out)

    @torch.no_grad()
    def estimate(self, obs: Mapping) -> np.ndarray:
        """One observation or a batch (``{view: (H, W, 3) | (B, H, W, 3) uint8, ...}``) -> ``(B, P)`` float32."""
        was = self.training
        self.eval()
        try:
            return self(view_batch(obs, self.config.image_keys, self.config.image_size)).numpy()
        finally:
            self.train(was)
