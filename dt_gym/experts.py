"""The scripted-expert interface shared by every simulator backend, and its noise model.

Envs that ship a privileged expert expose ``env.unwrapped.make_expert(noise=None, seed=None)`` returning a
:class:`ScriptedExpert`. The collector (``dt-gym collect``) drives it step by step through ``env.step``, so
observations are recorded exactly as a learned policy would see them.

Noise-injected experts produce the successful *and* failed interaction trials that Stage II world-model
training needs (paper, "Stage II: World Model Training").
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass

import numpy as np

from dt_gym.config_checks import check_numbers

__all__ = ["ExpertNoise", "ScriptedExpert"]


@dataclass
class ExpertNoise:
    """How to corrupt an expert. All zeros is the clean expert.

    Attributes:
        action_std: std of i.i.d. Gaussian noise added to every normalized action channel.
        waypoint_std: std (m) of Gaussian offsets added to the expert's Cartesian goals (grasp, place, handle).
        perturb_prob: probability per step of starting a random perturbation segment.
        perturb_steps: length of a perturbation segment (steps of random smooth actions).
        perturb_scale: magnitude of the perturbation actions (normalized units).
    """

    action_std: float = 0.0
    waypoint_std: float = 0.0
    perturb_prob: float = 0.0
    perturb_steps: int = 8
    perturb_scale: float = 0.5

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        for k in ("action_std", "waypoint_std", "perturb_prob", "perturb_scale"):
            if getattr(self, k) < 0:
                raise ValueError(f"ExpertNoise.{k} must be >= 0, got {getattr(self, k)}")
        if self.perturb_prob > 1:
            raise ValueError(f"ExpertNoise.perturb_prob must be <= 1, got {self.perturb_prob}")
        if self.perturb_steps < 1:
            raise ValueError("ExpertNoise.perturb_steps must be >= 1")

    @property
    def is_clean(self) -> bool:
        return self.action_std == 0 and self.waypoint_std == 0 and self.perturb_prob == 0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def preset(cls, name: str) -> ExpertNoise:
        """``"none"``, ``"low"``, ``"medium"``, ``"high"``: the levels ``dt-gym collect --noise`` accepts;
        ``"actuation"``: ``"medium"``'s action noise and perturbations with exact goals (no waypoint offsets), so a
        closed-loop expert's intended actions stay clean labels of the states the noise leads it to (DART)."""
        presets = {
            "none": cls(),
            "low": cls(action_std=0.05, waypoint_std=0.005, perturb_prob=0.01),
            "medium": cls(action_std=0.1, waypoint_std=0.01, perturb_prob=0.03),
            "high": cls(action_std=0.2, waypoint_std=0.02, perturb_prob=0.06),
            "actuation": cls(action_std=0.1, perturb_prob=0.03),
        }
        if name not in presets:
            raise ValueError(f"unknown noise preset {name!r}; choose from {sorted(presets)}")
        return presets[name]


class ScriptedExpert(abc.ABC):
    """A privileged, step-by-step expert: ``act`` is called once per ``env.step``.

    Implementations read privileged simulator state through the env they were made by, add
    :class:`ExpertNoise` where asked, and set :attr:`done` once their script has finished (the collector then
    stops the episode even if the env has not terminated). An expert that closes its loop on the simulator
    state every step may also report :attr:`intended_action`: the latest :meth:`act`'s action before the noise,
    which is then the clean expert's action at the state the noise led to (DART's label).
    """

    done: bool = False
    intended_action: np.ndarray | None = None

    @abc.abstractmethod
    def act(self, obs: dict, info: dict) -> np.ndarray:
        """Next normalized action ``(A,)`` in ``[-1, 1]`` given the latest observation and info."""
