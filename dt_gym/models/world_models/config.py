"""Configuration of the trajectory world models: :class:`WorldModelConfig` and its size presets.

Every width left at ``None`` is filled from :data:`PRESETS` in ``__post_init__``, so a config always holds
concrete numbers and ``WorldModelConfig.from_dict(c.to_dict()) == c``. ``small`` trains on 2 CPU cores;
``paper`` matches the ~49M parameters of the paper's efficiency table ("Computational Efficiency"); the exact
count per architecture is printed by ``benchmarks/bench_world_model.py``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from dt_gym.config_checks import check_numbers
from dt_gym.models.encoders import ImageEncoderConfig, image_hw

__all__ = ["ARCHS", "PRESETS", "WorldModelConfig"]

ARCHS = ("gru", "transformer", "cross_attention", "diffusion")

_SMALL_IMAGE = {"channels": (16, 32, 64, 64), "out_dim": 128, "token_grid": 3, "num_keypoints": 16}
_PAPER_IMAGE = {"channels": (64, 128, 256, 512), "out_dim": 512, "token_grid": 4, "num_keypoints": 64}
# Per (preset, arch): width, depth, heads, state MLP width, image encoder. The paper sizes are chosen so that
# every architecture lands at about 49M parameters (the GRU is the paper's; the others are sized alike so the
# architecture comparison is at equal capacity).
PRESETS: dict[str, dict[str, dict]] = {
    "small": {
        arch: {"width": 128, "depth": 2, "num_heads": 4, "state_hidden": 128, "image_encoder": _SMALL_IMAGE}
        for arch in ARCHS
    },
    "paper": {
        "gru": {"width": 1176, "depth": 3, "num_heads": 8, "state_hidden": 512, "image_encoder": _PAPER_IMAGE},
        "transformer": {"width": 720, "depth": 6, "num_heads": 8, "state_hidden": 512,
                        "image_encoder": _PAPER_IMAGE},
        "cross_attention": {"width": 760, "depth": 4, "num_heads": 8, "state_hidden": 512,
                            "image_encoder": _PAPER_IMAGE},
        "diffusion": {"width": 768, "depth": 5, "num_heads": 8, "state_hidden": 512,
                      "image_encoder": _PAPER_IMAGE},
    },
}


@dataclass
class WorldModelConfig:
    """Hyper-parameters of one trajectory world model ``W(head_rgb, wrist_rgb, state, actions) -> (H, 7)``."""

    arch: str = "gru"  # predictor: "gru" (the paper's), "transformer" (one-shot), "cross_attention", "diffusion"
    preset: str = "small"  # fills every None size below: "small" (2 CPU cores) or "paper" (~49M parameters)
    embodiment: str = "arx_lift_analogue"  # dt_gym.embodiment name; fixes action width A and state width S
    horizon: int = 16  # H: actions per candidate chunk = waypoints per predicted trajectory
    image_size: tuple[int, int] = (96, 96)  # (height, width) of the camera images the model accepts (an int: square)
    relative: bool = True  # predict waypoints as offsets from the current EE pose (see world_models.targets)
    kinematic_prior: bool = False  # predict the deviation from the chunk's open-loop FK rollout, also an input
    value_head: bool = False  # also predict success-to-go (the refiner's value score), trained on the trials
    value_discount: float = 0.99  # gamma of the success-to-go target gamma ** (steps to success)
    value_weight: float = 1.0  # weight of the value head's cross-entropy in the training loss
    width: int | None = None  # model width D: context vector, tokens, GRU hidden state
    depth: int | None = None  # GRU layers, or transformer blocks of the attention models
    num_heads: int | None = None  # attention heads (token readout of every arch; transformer blocks)
    mlp_ratio: int = 4  # feed-forward width of a transformer block, in multiples of D
    state_hidden: int | None = None  # hidden width of the two-layer state MLP
    image_encoder: ImageEncoderConfig | None = None  # per-view CNN (one per camera, weights not shared)
    dropout: float = 0.0  # dropout inside attention blocks and between GRU layers
    position_weight: float = 1.0  # weight of the MSE on standardized waypoint positions
    rotation_weight: float = 10.0  # weight of the double-cover-aware rotation loss mean(1 - <q, q_hat>^2)
    diffusion_steps: int = 10  # Euler steps of the flow-matching sampler (diffusion only)
    time_beta_alpha: float = 1.5  # flow time s ~ Beta(alpha, beta) * 0.999 + 0.001 (openpi; diffusion only)
    time_beta_beta: float = 1.0  # second Beta parameter of the flow time distribution (diffusion only)

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        if self.arch not in ARCHS:
            raise ValueError(f"WorldModelConfig.arch must be one of {ARCHS}, got {self.arch!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"WorldModelConfig.preset must be one of {tuple(PRESETS)}, got {self.preset!r}")
        if not isinstance(self.embodiment, str) or not self.embodiment:
            raise ValueError(f"WorldModelConfig.embodiment must name the embodiment, "
                             f"got {self.embodiment!r}")
        preset = PRESETS[self.preset][self.arch]
        for k in ("width", "depth", "num_heads", "state_hidden"):
            if getattr(self, k) is None:
                setattr(self, k, preset[k])
        if self.image_encoder is None:
            self.image_encoder = ImageEncoderConfig(**preset["image_encoder"])
        elif isinstance(self.image_encoder, dict):
            enc = dict(self.image_encoder)
            enc["channels"] = tuple(enc.get("channels", ImageEncoderConfig.channels))
            self.image_encoder = ImageEncoderConfig(**enc)
        elif not isinstance(self.image_encoder, ImageEncoderConfig):
            raise TypeError(f"WorldModelConfig.image_encoder must be an ImageEncoderConfig or dict, got "
                            f"{type(self.image_encoder).__name__}")
        self.image_size = image_hw(self.image_size, "WorldModelConfig.image_size")
        for k in ("horizon", "width", "depth", "num_heads", "mlp_ratio", "state_hidden",
                  "diffusion_steps"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"WorldModelConfig.{k} must be a positive int, got {v!r}")
        if self.width % self.num_heads:
            raise ValueError(f"WorldModelConfig.width ({self.width}) must be divisible by num_heads "
                             f"({self.num_heads})")
        n_down = len(self.image_encoder.channels)
        if min(self.image_size) < 2**n_down:
            raise ValueError(f"WorldModelConfig.image_size ({self.image_size}) is too small for the "
                             f"{n_down} stride-2 stages of image_encoder (need >= {2**n_down})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"WorldModelConfig.dropout must be in [0, 1), got {self.dropout}")
        for k in ("position_weight", "rotation_weight", "time_beta_alpha", "time_beta_beta"):
            if not getattr(self, k) >= 0.0:
                raise ValueError(f"WorldModelConfig.{k} must be >= 0, got {getattr(self, k)}")
        if self.time_beta_alpha == 0 or self.time_beta_beta == 0:
            raise ValueError("WorldModelConfig.time_beta_alpha and time_beta_beta must be > 0")
        if not isinstance(self.relative, bool):
            raise ValueError(f"WorldModelConfig.relative must be a bool, got {self.relative!r}")
        if not isinstance(self.value_head, bool):
            raise ValueError(f"WorldModelConfig.value_head must be a bool, got {self.value_head!r}")
        if not 0.0 < self.value_discount <= 1.0 or self.value_weight < 0:
            raise ValueError("WorldModelConfig: need 0 < value_discount <= 1 and value_weight >= 0")
        if not isinstance(self.kinematic_prior, bool):
            raise ValueError(f"WorldModelConfig.kinematic_prior must be a bool, got {self.kinematic_prior!r}")

    def to_dict(self) -> dict:
        """JSON-serialisable dict (the ``config`` entry of a checkpoint's ``config.json``)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["image_encoder"] = self.image_encoder.to_dict()
        d["image_size"] = list(self.image_size)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> WorldModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise a ``ValueError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"WorldModelConfig.from_dict: unknown fields {unknown}")
        return cls(**d)
