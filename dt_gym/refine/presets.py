"""Named refinement settings: the scorers on their own and the configurations the tables compare.

``scorer_config("consensus")`` is "the consensus score alone" on top of any base config; :data:`PRESETS` are the
full refiners the ablation's variants name (the paper's rule, the random-candidate controls of each source, ...);
:data:`NAMED_CONFIGS` are the exact configurations of the refiner sweep (``named_config("policy8_consensus")``),
which ``DreamTrajectoryPolicy.from_bundle(bundle, policy="traj", refiner="policy8_consensus")`` runs as named.
"""

from __future__ import annotations

from dt_gym.refine.config import RefinerConfig

__all__ = ["SCORERS", "PRESETS", "NAMED_CONFIGS", "scorer_config", "preset", "named_config", "available_scorers"]

# each score term alone (other weights zero); "paper" is the paper's objective
_OFF = {"lam": 0.0, "eta": 0.0, "w_consensus": 0.0, "w_coherence": 0.0, "w_value": 0.0, "w_verifier": 0.0,
        "w_reference": 0.0}
SCORERS: dict[str, dict] = {
    "paper": {**_OFF, "lam": 0.5, "eta": 1e-3},
    "plan": {**_OFF, "lam": 1.0},
    "smooth": {**_OFF, "eta": 1.0},
    "consensus": {**_OFF, "w_consensus": 1.0},
    "coherence": {**_OFF, "w_coherence": 1.0},
    "value": {**_OFF, "w_value": 1.0},  # needs a world model with a value head
    "verifier": {**_OFF, "w_verifier": 1.0},  # needs a same-state verifier (dt-gym train-verifier)
    "reference": {**_OFF, "w_reference": 1.0},  # needs a reference policy on the refiner (attach_reference)
}
# the scorers that need more than a world model's predictions (a reference policy is never the world model's)
NEEDS = {"value": "has_value_head", "verifier": "verifier", "reference": "reference_policy"}


def available_scorers(world_model) -> list[str]:
    """The :data:`SCORERS` this world model can score with (the value head and a verifier are optional)."""
    return [n for n in SCORERS if n not in NEEDS or getattr(world_model, NEEDS[n], None)]


PRESETS: dict[str, dict] = {
    "paper": {},  # RefinerConfig.paper()
    "random_perturb": {"predictor": "none", "rule": "random", "source": "perturb"},
    "random_policy": {"predictor": "none", "rule": "random", "source": "policy", "num_candidates": 16},
    "random_renoise": {"predictor": "none", "rule": "random", "source": "renoise", "num_candidates": 16},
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


_POLICY16 = {"source": "policy", "num_candidates": 16}
_CONSENSUS = {"lam": 0.0, "eta": 0.0, "w_consensus": 1.0}
# name -> RefinerConfig field changes on the paper's rule (None: the unrefined policy; "default": RefinerConfig())
NAMED_CONFIGS: dict[str, dict | str | None] = {
    "unrefined": None,
    "paper": {},
    "default": "default",
    "random_perturb30": {"predictor": "none", "rule": "random"},
    "random_policy16": {"predictor": "none", "rule": "random", **_POLICY16},
    "random_policy8": {"predictor": "none", "rule": "random", "source": "policy", "num_candidates": 8},
    "perturb30_consensus": {**_CONSENSUS},
    "policy16_paper": {**_POLICY16},
    "policy16_consensus": {**_POLICY16, **_CONSENSUS},
    "policy16_consensus_margin": {**_POLICY16, **_CONSENSUS, "rule": "margin"},
    "policy8_consensus": {**_CONSENSUS, "source": "policy", "num_candidates": 8},
    "policy8_consensus_k4": {**_CONSENSUS, "source": "policy", "num_candidates": 8, "sample_steps": 4},
    "policy16_consensus_k4": {**_POLICY16, **_CONSENSUS, "sample_steps": 4},
    "policy8_consensus_bf16": {**_CONSENSUS, "source": "policy", "num_candidates": 8, "sample_precision": "bf16"},
    "policy16_consensus_bf16": {**_POLICY16, **_CONSENSUS, "sample_precision": "bf16"},
    "policy16_consensus_k5_bf16": {**_POLICY16, **_CONSENSUS, "sample_steps": 5, "sample_precision": "bf16"},
    "renoise16_consensus_bf16": {**_CONSENSUS, "source": "renoise", "num_candidates": 16, "sample_precision": "bf16"},
    "policy16_coherence": {**_POLICY16, "lam": 0.0, "eta": 0.0, "w_coherence": 1.0},
    "policy16_consensus_coherence": {**_POLICY16, **_CONSENSUS, "w_coherence": 1.0},
    "renoise16_consensus": {**_CONSENSUS, "source": "renoise", "num_candidates": 16},
    "policy16_value": {**_POLICY16, "lam": 0.0, "eta": 0.0, "w_value": 1.0},
    "policy16_consensus_value": {**_POLICY16, **_CONSENSUS, "w_value": 1.0},
    "perturb30_value": {"lam": 0.0, "eta": 0.0, "w_value": 1.0},
    "random_renoise16": {"predictor": "none", "rule": "random", "source": "renoise", "num_candidates": 16},
    # the default's refinement at an episode's first replan only (the chunk effect is at t = 0: issue 25 labels)
    "policy8_consensus_first1": {**_CONSENSUS, "source": "policy", "num_candidates": 8, "refine_replans": 1},
    "policy8_consensus_first2": {**_CONSENSUS, "source": "policy", "num_candidates": 8, "refine_replans": 2},
    "policy16_consensus_first1": {**_POLICY16, **_CONSENSUS, "refine_replans": 1},
    # the policy's samples closest to a reference policy's chunk (the shipped modular camera policy of the task:
    # dt_gym.modular_policy.reference_for_env), at every replan or the first k only
    "policy16_reference": {**_POLICY16, "lam": 0.0, "eta": 0.0, "w_reference": 1.0},
    "policy16_reference_first1": {**_POLICY16, "lam": 0.0, "eta": 0.0, "w_reference": 1.0, "refine_replans": 1},
    "policy16_reference_first6": {**_POLICY16, "lam": 0.0, "eta": 0.0, "w_reference": 1.0, "refine_replans": 6},
    "random_policy16_first6": {"predictor": "none", "rule": "random", **_POLICY16, "refine_replans": 6},  # its control
    # half the candidates: about half the refined replan's cost (the registered 16-candidate arm cost 3.46x)
    "policy8_reference_first6": {"source": "policy", "num_candidates": 8, "lam": 0.0, "eta": 0.0, "w_reference": 1.0,
                                 "refine_replans": 6},
    # the default's candidates (the proposal + 7 policy samples) under true simulator rollouts: what a perfect
    # world model would make of the same score
    "oracle_policy8": {**_CONSENSUS, "source": "policy", "num_candidates": 8, "predictor": "oracle"},
}
# each score term of SCORERS alone on the default's candidates: policy8_plan, ...
NAMED_CONFIGS.update({f"policy8_{name}": {"source": "policy", "num_candidates": 8, **terms}
                      for name, terms in SCORERS.items() if name not in ("paper", "consensus")})


def named_config(name: str, seed: int = 0) -> RefinerConfig:
    """The exact :class:`RefinerConfig` of configuration ``name`` of :data:`NAMED_CONFIGS` (``predictor="none"``
    for ``unrefined``)."""
    if name not in NAMED_CONFIGS:
        raise ValueError(f"unknown refiner configuration {name!r}; choose from {sorted(NAMED_CONFIGS)}")
    changes = NAMED_CONFIGS[name]
    if changes is None:
        return RefinerConfig(predictor="none", seed=seed)
    if changes == "default":
        return RefinerConfig(seed=seed)
    # a name without "_bf16" was measured with fp32 extra samples: pin it, whatever the library default becomes
    return RefinerConfig.paper(seed=seed, **{"sample_precision": "fp32", **changes})
