"""A state-only chunk policy: proprioception + privileged object state -> an action chunk, by regression.

Not part of DreamTrajectory. It is the *ceiling* of the factor study on contact failures (issue 26, "a state-only
policy on the same demos"): behaviour cloning from the very demos the image policy was trained on, but with
perfect perception (the object positions the cameras would have to see, ``ArxLiftEnv.privileged_state()``). If it
also fails at contact, the demos (clean expert paths that never show a recovery) limit the image policy, not its
vision; if it succeeds, perception at 64 px does.

The scripted experts are deterministic functions of the simulator state, so a deterministic MSE regression of
the chunk is the matching learner (no multimodality for a generative head to model). Inputs are standardized
with training statistics that travel in the checkpoint (``normalizer.input_*``); actions are the env's normalized
``[-1, 1]`` actions, bounded by ``tanh``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from dt_gym.checkpoint import PretrainedModel
from dt_gym.config_checks import check_numbers
from dt_gym.embodiment import get_embodiment
from dt_gym.models.encoders import MLP
from dt_gym.normalize import Normalizer

__all__ = ["StatePolicyConfig", "StateChunkPolicy"]


@dataclass
class StatePolicyConfig:
    """Shape of a :class:`StateChunkPolicy`.

    Attributes:
        input_dim: width of one input row (``state_dim`` proprioception + the privileged object state).
        horizon: actions per chunk (H = 16, as the image policy's).
        hidden: width of each hidden layer; depth: hidden layers.
        embodiment: the robot whose normalized actions it outputs.
    """

    input_dim: int = 40
    horizon: int = 16
    hidden: int = 512
    depth: int = 3
    embodiment: str = "arx_lift_analogue"

    def __post_init__(self):
        check_numbers(self)
        for k in ("input_dim", "horizon", "hidden", "depth"):
            if getattr(self, k) < 1:
                raise ValueError(f"StatePolicyConfig.{k} must be >= 1, got {getattr(self, k)}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StatePolicyConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"StatePolicyConfig.from_dict: unknown fields {sorted(unknown)}")
        return cls(**d)


class StateChunkPolicy(PretrainedModel, nn.Module):
    """``(B, input_dim)`` float inputs -> ``(B, horizon, action_dim)`` normalized actions in ``[-1, 1]``.

    Args:
        config: the shape.
        stats: ``{"input": {"mean": [...], "std": [...]}}`` training statistics of the inputs.
        embodiment: the :class:`~dt_gym.embodiment.Embodiment` (default: ``config.embodiment``'s).
    """

    checkpoint_kind = "state_chunk_policy"
    config_class = StatePolicyConfig

    def __init__(self, config: StatePolicyConfig, stats: dict, embodiment=None):
        nn.Module.__init__(self)
        self.config = config
        self.embodiment = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        self.normalizer = Normalizer(stats)
        if self.normalizer.dim("input") != config.input_dim:
            raise ValueError(f"StateChunkPolicy: input statistics have {self.normalizer.dim('input')} dims, the "
                             f"config says input_dim={config.input_dim}")
        self.action_dim = self.embodiment.action_dim
        self.net = MLP(config.input_dim, config.hidden, config.horizon * self.action_dim, depth=config.depth)

    @classmethod
    def _from_checkpoint(cls, config, stats: dict, embodiment, **kwargs):
        return cls(config, stats, embodiment)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        if inputs.ndim != 2 or inputs.shape[1] != self.config.input_dim:
            raise ValueError(f"StateChunkPolicy: inputs must be (B, {self.config.input_dim}), got "
                             f"{tuple(inputs.shape)}")
        out = self.net(self.normalizer.normalize("input", inputs.float()))
        return torch.tanh(out).view(-1, self.config.horizon, self.action_dim)

    @torch.no_grad()
    def predict_chunk(self, inputs) -> torch.Tensor:
        """One ``(input_dim,)`` or ``(B, input_dim)`` input (array or tensor) -> ``(B, H, A)`` chunk; NaN refused."""
        x = torch.as_tensor(inputs, dtype=torch.float32)
        x = x[None] if x.ndim == 1 else x
        if not torch.isfinite(x).all():
            raise ValueError("StateChunkPolicy.predict_chunk: inputs contain NaN or inf")
        was = self.training
        self.eval()
        try:
            return self(x)
        finally:
            self.train(was)
