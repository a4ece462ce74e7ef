"""Configuration of the trajectory-guided flow-matching policy (:mod:`dt_gym.models.policy_model`).

Two presets: ``"small"`` trains from scratch on 2 CPU cores in tens of minutes; ``"paper"`` has the width and
depth of pi0 / pi0.5's 300M-parameter action expert (Gemma 300M: width 1024, 18 layers, 8 heads) with a larger
image encoder, for a GPU. Both build the same architecture.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from dt_gym.config_checks import check_numbers
from dt_gym.models.encoders import ImageEncoderConfig, image_hw
from dt_gym.models.text import TextConfig
from dt_gym.models.transformer import GELU_APPROXIMATIONS

__all__ = ["PolicyModelConfig", "PRESETS"]


@dataclass
class PolicyModelConfig:
    embodiment: str = "arx_lift_analogue"  # name of the Embodiment (a shipped one, or the user's passed to the model)
    horizon: int = 16  # H: trajectory waypoints and actions per chunk (paper: shared horizon)
    trajectory_guidance: bool = True  # False: no trajectory stream (paper's "DT w/o trajectory guidance")
    num_inference_steps: int = 10  # K Euler steps from t = 1 (noise) to t = 0 (data)
    image_size: tuple[int, int] = (96, 96)  # (height, width) every camera image must have (an int: square)
    d_model: int = 128  # token width of the action expert
    num_layers: int = 4  # Transformer blocks
    num_heads: int = 4  # attention heads (d_model must be divisible by it)
    mlp_ratio: float = 4.0  # MLP hidden width / d_model
    dropout: float = 0.0  # attention and MLP dropout while training
    gelu: str = "none"  # the expert MLPs' GELU: "none" (exact, erf) or "tanh" (older checkpoints; slower on CPUs)
    share_image_encoder: bool = True  # one CNN for both views (+ learned view embeddings); False: one per view
    image_encoder: ImageEncoderConfig = field(default_factory=ImageEncoderConfig)  # per-view CNN (tokens)
    text: TextConfig = field(default_factory=TextConfig)  # instruction vocabulary / encoder choice
    lambda_traj: float = 1.0  # lambda_tau of Eq. vla_flow_loss
    lambda_action: float = 1.0  # lambda_a of Eq. vla_flow_loss
    time_beta_alpha: float = 1.5  # flow time t = Beta(alpha, beta) * scale + offset (pi0)
    time_beta_beta: float = 1.0  # see time_beta_alpha
    time_scale: float = 0.999  # see time_beta_alpha
    time_offset: float = 0.001  # see time_beta_alpha
    time_min_period: float = 4e-3  # shortest period of the sinusoidal time embedding (pi0)
    time_max_period: float = 4.0  # longest period of the sinusoidal time embedding (pi0)

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        if isinstance(self.image_encoder, dict):
            self.image_encoder = ImageEncoderConfig(**{**self.image_encoder,
                                                       "channels": tuple(self.image_encoder["channels"])})
        if isinstance(self.text, dict):
            self.text = TextConfig(**self.text)
        self.image_size = image_hw(self.image_size, "PolicyModelConfig.image_size")
        if not isinstance(self.embodiment, str) or not self.embodiment:
            raise ValueError(f"PolicyModelConfig.embodiment must name the embodiment, got {self.embodiment!r}")
        for name in ("horizon", "num_inference_steps", "d_model", "num_layers", "num_heads"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"PolicyModelConfig.{name} must be a positive integer, got {getattr(self, name)}")
        if self.d_model % self.num_heads or self.d_model % 2:
            raise ValueError(f"PolicyModelConfig: d_model {self.d_model} must be even and divisible by num_heads "
                             f"{self.num_heads}")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ValueError(f"PolicyModelConfig.image_size must be (height, width) >= 8, got {self.image_size}")
        if self.gelu not in GELU_APPROXIMATIONS:
            raise ValueError(f"PolicyModelConfig.gelu must be one of {GELU_APPROXIMATIONS}, got {self.gelu!r}")
        if self.mlp_ratio <= 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError("PolicyModelConfig: need mlp_ratio > 0 and 0 <= dropout < 1")
        if self.lambda_traj < 0 or self.lambda_action <= 0:
            raise ValueError("PolicyModelConfig: need lambda_traj >= 0 and lambda_action > 0")
        if self.time_beta_alpha <= 0 or self.time_beta_beta <= 0:
            raise ValueError("PolicyModelConfig: Beta time-sampling parameters must be > 0")
        if not (self.time_scale > 0 and self.time_offset >= 0 and self.time_scale + self.time_offset <= 1 + 1e-9):
            raise ValueError("PolicyModelConfig: need time_scale > 0, time_offset >= 0, scale + offset <= 1")
        if not 0 < self.time_min_period < self.time_max_period:
            raise ValueError("PolicyModelConfig: need 0 < time_min_period < time_max_period")

    @classmethod
    def preset(cls, name: str, **overrides) -> PolicyModelConfig:
        """A named preset (``"small"`` or ``"paper"``) with field overrides, e.g.
        ``PolicyModelConfig.preset("small", embodiment="fetch_mshab", text=TextConfig(vocabulary=vocab))``."""
        if name not in PRESETS:
            raise ValueError(f"unknown PolicyModelConfig preset {name!r}; known: {sorted(PRESETS)}")
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"PolicyModelConfig.preset: unknown fields {sorted(unknown)}")
        return cls(**{**PRESETS[name](), **overrides})

    def to_dict(self) -> dict:
        """JSON-serialisable dict (nested configs as dicts, tuples as lists); inverse of :meth:`from_dict`."""
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        d["image_encoder"] = self.image_encoder.to_dict()
        d["text"] = self.text.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyModelConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"PolicyModelConfig.from_dict: unknown fields {sorted(unknown)} (config from a "
                             f"newer dt_gym?)")
        return cls(**d)

    def diff(self, other: PolicyModelConfig) -> list[str]:
        """Names of the fields (``text.vocabulary`` style for nested ones) whose values differ."""
        a, b = self.to_dict(), other.to_dict()
        out = []
        for k in a:
            if isinstance(a[k], dict):
                out += [f"{k}.{kk}" for kk in a[k] if a[k][kk] != b[k].get(kk)]
            elif a[k] != b[k]:
                out.append(k)
        return out


PRESETS = {
    # 1.14M parameters (ARX LIFT); 33 prefix tokens (2 x 16 image tokens, state) + the words, + 32 suffix tokens.
    "small": lambda: dict(d_model=128, num_layers=4, num_heads=4, image_size=(96, 96),
                          image_encoder=ImageEncoderConfig(channels=(32, 64, 96, 128), out_dim=128, token_grid=4)),
    # pi0's action-expert size (Gemma 300M: width 1024, depth 18, 8 heads) with a deeper CNN and 64 tokens per view.
    "paper": lambda: dict(d_model=1024, num_layers=18, num_heads=8, image_size=(224, 224),
                          image_encoder=ImageEncoderConfig(channels=(64, 128, 256, 512, 512), out_dim=512,
                                                           token_grid=8, num_keypoints=64)),
}
