"""Observation encoders shared by the policy and the world models (trained from scratch, no hub weights).

* :class:`ImageEncoder`: a small GroupNorm CNN over one ``(B, H, W, 3)`` uint8 camera view, returning a fixed
  grid of tokens (for attention) and a pooled vector from spatial-softmax keypoints (for recurrent/MLP heads;
  keypoints carry *where* things are, which is what manipulation needs).
* :class:`MLP`: the state / action embedding block.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from dt_gym.config_checks import check_numbers
from dt_gym.models.precision import FP32GroupNorm

__all__ = ["ImageEncoderConfig", "ImageEncoder", "SpatialSoftmax", "MLP", "images_to_float", "resize_images",
           "image_hw"]


def image_hw(size, what: str = "image_size") -> tuple[int, int]:
    """A model's camera resolution as ``(height, width)``: an int means a square image; ``ValueError`` naming
    ``what`` for anything that is not one or two positive ints."""
    hw = (size, size) if isinstance(size, int) and not isinstance(size, bool) else size
    try:
        hw = tuple(hw)
    except TypeError:
        raise ValueError(f"{what} must be an int or (height, width), got {size!r}") from None
    if len(hw) != 2 or any(isinstance(v, bool) or not isinstance(v, int) or v <= 0 for v in hw):
        raise ValueError(f"{what} must be an int or (height, width) of positive ints, got {size!r}")
    return hw


def images_to_float(images: torch.Tensor) -> torch.Tensor:
    """``(B, H, W, 3)`` uint8 (or float in [0, 1]) channel-last images to ``(B, 3, H, W)`` float in [-1, 1]."""
    if images.dim() != 4 or images.shape[-1] != 3:
        raise ValueError(f"images must be (B, H, W, 3), got {tuple(images.shape)}")
    x = images.permute(0, 3, 1, 2)
    x = x.float() / 255.0 if images.dtype == torch.uint8 else x.float()
    return x * 2.0 - 1.0


def resize_images(images: torch.Tensor, size: int | tuple[int, int]) -> torch.Tensor:
    """Resize ``(B, H, W, 3)`` uint8 images to ``size`` with area interpolation (anti-aliased downsampling);
    returns the input unchanged when it already has that size. Lets a model trained at one camera resolution
    run on an env rendering another (the policy object and the refine wrapper call it)."""
    hw = image_hw(size)
    if images.dim() != 4 or images.shape[-1] != 3:
        raise ValueError(f"images must be (B, H, W, 3), got {tuple(images.shape)}")
    if tuple(images.shape[1:3]) == hw:
        return images
    x = F.interpolate(images.permute(0, 3, 1, 2).float(), size=hw, mode="area")
    if images.dtype == torch.uint8:
        x = x.round().clamp(0, 255).to(torch.uint8)
    return x.permute(0, 2, 3, 1).contiguous()


@dataclass
class ImageEncoderConfig:
    channels: tuple[int, ...] = (32, 64, 96, 128)  # conv widths; each stage halves the resolution
    out_dim: int = 128  # token / pooled feature width
    token_grid: int = 4  # tokens are an adaptive-average-pooled token_grid x token_grid feature grid
    num_keypoints: int = 32  # spatial-softmax keypoints behind the pooled vector

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        if not self.channels or any(c <= 0 for c in self.channels):
            raise ValueError(f"ImageEncoderConfig.channels must be positive, got {self.channels}")
        if self.out_dim <= 0 or self.token_grid <= 0 or self.num_keypoints <= 0:
            raise ValueError("ImageEncoderConfig: out_dim, token_grid and num_keypoints must be > 0")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


def _groups(c: int) -> int:
    for g in (8, 4, 2, 1):
        if c % g == 0:
            return g
    return 1


class SpatialSoftmax(nn.Module):
    """Expected 2-D image coordinates of ``num_keypoints`` learned heat maps: ``(B, C, h, w) -> (B, 2K)``."""

    def __init__(self, in_channels: int, num_keypoints: int):
        super().__init__()
        self.proj = nn.Conv2d(in_channels, num_keypoints, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, _, h, w = x.shape
        heat = self.proj(x).flatten(2).softmax(-1)  # (B, K, h*w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(h * w, 2)  # (h*w, 2)
        return (heat @ grid).reshape(B, -1)


class ImageEncoder(nn.Module):
    """One camera view ``(B, H, W, 3)`` -> tokens ``(B, token_grid**2, out_dim)`` and pooled ``(B, out_dim)``."""

    def __init__(self, cfg: ImageEncoderConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ImageEncoderConfig()
        layers, c_in = [], 3
        for i, c in enumerate(cfg.channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), FP32GroupNorm(_groups(c), c), nn.SiLU()]
            c_in = c
        self.backbone = nn.Sequential(*layers)
        self.to_token = nn.Linear(c_in, cfg.out_dim)
        self.token_pos = nn.Parameter(torch.zeros(cfg.token_grid**2, cfg.out_dim))
        nn.init.normal_(self.token_pos, std=0.02)
        self.keypoints = SpatialSoftmax(c_in, cfg.num_keypoints)
        self.to_pooled = nn.Sequential(nn.Linear(2 * cfg.num_keypoints + c_in, cfg.out_dim), nn.SiLU(),
                                       nn.Linear(cfg.out_dim, cfg.out_dim))

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feat = self.backbone(images_to_float(images))  # (B, C, h, w)
        g = self.cfg.token_grid
        tokens = self.to_token(F.adaptive_avg_pool2d(feat, g).flatten(2).transpose(1, 2)) + self.token_pos
        pooled = self.to_pooled(torch.cat([self.keypoints(feat), feat.mean((2, 3))], -1))
        return tokens, pooled


class MLP(nn.Sequential):
    """``Linear -> SiLU -> ... -> Linear`` with ``depth`` hidden layers of width ``hidden``."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int, depth: int = 1):
        layers, d = [], in_dim
        for _ in range(depth):
            layers += [nn.Linear(d, hidden), nn.SiLU()]
            d = hidden
        layers.append(nn.Linear(d, out_dim))
        super().__init__(*layers)
