"""Named refinement settings: the scorers on their own and the configurations the ablation compares.

``scorer_config("consensus")`` is "the consensus score alone" on top of any base config; :data:`PRESETS` are the
full refiners the closed-loop tables name (the paper's rule, the random-candidate controls of each source, ...).
"""

from __future__ import annotations

from dt_gym.refine.config import RefinerConfig

__all__ = ["SCORERS", "PRESETS", "scorer_config", "preset", "available_scorers"]

# each score term alone (other weights zero); "paper" is the paper's objective
_OFF = {"lam": 0.0, "eta": 0.0, "w_consensus": 0.0, "w_coherence": 0.0, "w_value": 0.0, "w_verifier": 0.0}
SCORERS: dict[str, dict] = {
    "paper": {**_OFF, "lam": 0.5, "eta": 1e-3},
    "plan": {**_OFF, "lam": 1.0},
    "smooth": {**_OFF, "eta": 1.0},
    "consensus": {**_OFF, "w_consensus": 1.0},
    "coherence": {**_OFF, "w_coherence": 1.0},
    "value": {**_OFF, "w_value": 1.0},  # needs a world model with a value head
    "verifier": {**_OFF, "w_verifier": 1.0},  # needs a same-state verifier (dt-gym train-verifier)
}
# the scorers that need more than a world model's predictions
NEEDS = {"value": "has_value_head", "verifier": "verifier"}


def available_scorers(world_model) -> list[str]:
    """The :data:`SCORERS` this world model can score with (the value head and a verifier are optional)."""
    return [n for n in SCORERS if n not in NEEDS or getattr(world_model, NEEDS[n], None)]


PRESETS: dict[str, dict] = {
    "paper": {},  # RefinerConfig.paper()
    "random_perturb": {"selection": "random", "source": "perturb"},
    "random_policy": {"selection": "random", "source": "policy", "num_candidates": 16},
    "random_renoise": {"selection": "random", "source": "renoise", "num_candidates": 16},
}


def scorer_config(name: str, base: RefinerConfig | None = None) -> RefinerConfig:
    """``base`` (default: the paper's rule) scoring with the score term ``name`` of :data:`SCORERS` alone."""
    if name not in SCORERS:
        raise ValueError(f"unknown scorer {name!r}; choose from {sorted(SCORERS)}")
    return (base or RefinerConfig.paper()).replace(**SCORERS[name])


def preset(name: str, **changes) -> RefinerConfig:
    """A named full refiner of :data:`PRESETS` (on the paper's rule), with field changes."""
    if name not in PRESETS:
        raise ValueError(f"unknown refiner preset {name!r}; choose from {sorted(PRESETS)}")
    return RefinerConfig.paper(**{**PRESETS[name], **changes})
