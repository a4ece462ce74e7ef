"""The one registry of named policy settings: a :class:`Variant` is a policy component of a checkpoint bundle, the
refinement it runs (derived from a base :class:`~dt_gym.refine.RefinerConfig`) and the label its table rows carry.

``DreamTrajectoryPolicy.from_bundle(bundle, "dt_paper")`` builds a variant by name; every table, the ablation and
``dt-gym eval --variants`` read names and labels from here. A new variant is one :func:`register_variant` call::

    register_variant("policy32_consensus", "policy_traj",
                     lambda base: base.replace(source="policy", num_candidates=32, lam=0.0, eta=0.0,
                                               w_consensus=1.0),
                     "traj + 32 policy samples, consensus")

A variant decides some refiner fields (``dt_paper`` the whole rule, ``random_policy`` the source and the count);
:func:`variant_refiner` refuses a user's value for a field the variant would replace, so a flag is never
silently dropped. To run one exact configuration, skip variants: ``from_bundle(bundle, policy="traj",
refiner=config)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import NamedTuple

from dt_gym.refine import RefinerConfig
from dt_gym.refine.presets import SCORERS, preset, scorer_config

__all__ = ["Variant", "VARIANTS", "register_variant", "variant_refiner", "variant_label", "POLICY_COMPONENTS"]

# the short policy names of from_bundle(policy=...) -> the bundle component holding that policy
POLICY_COMPONENTS = {"traj": "policy_traj", "action_only": "policy_action_only"}


class Variant(NamedTuple):
    """A named setting (indexable as ``(component, refiner)`` too)."""

    component: str  # the bundle component holding the policy: policy_traj or policy_action_only
    refiner: Callable[[RefinerConfig], RefinerConfig]  # base RefinerConfig -> the one this variant runs
    label: str  # the row label of the tables


VARIANTS: dict[str, Variant] = {}


def register_variant(name: str, component: str, refiner: Callable[[RefinerConfig], RefinerConfig],
                     label: str) -> Variant:
    """Add variant ``name`` (refused if taken or malformed); returns it."""
    if not name.isidentifier():
        raise ValueError(f"variant name {name!r}: use letters, digits and _ only")
    if name in VARIANTS:
        raise ValueError(f"variant {name!r} is registered already")
    if component not in POLICY_COMPONENTS.values():
        raise ValueError(f"variant {name!r}: component must be one of {sorted(POLICY_COMPONENTS.values())}, "
                         f"got {component!r}")
    if not callable(refiner):
        raise TypeError(f"variant {name!r}: refiner must map a base RefinerConfig to a RefinerConfig")
    VARIANTS[name] = Variant(component, refiner, label)
    return VARIANTS[name]


def variant_refiner(name: str, base: RefinerConfig | None = None, given: Iterable[str] = ()) -> RefinerConfig:
    """The :class:`RefinerConfig` variant ``name`` runs on ``base`` (default ``RefinerConfig()``). ``given``: the
    fields the user set explicitly; a variant that would replace one of them raises ``ValueError`` naming it."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; choose from {tuple(VARIANTS)}")
    base = base or RefinerConfig()
    rc = VARIANTS[name].refiner(base)
    if not isinstance(rc, RefinerConfig):
        raise TypeError(f"variant {name!r} made a {type(rc).__name__}, not a RefinerConfig")
    fields = {f.name for f in dataclasses.fields(RefinerConfig)}
    replaced = sorted(f for f in set(given) & fields if getattr(rc, f) != getattr(base, f))
    if replaced:
        shown = ", ".join(f"{f}={getattr(base, f)!r} -> {getattr(rc, f)!r}" for f in replaced)
        raise ValueError(f"variant {name!r} sets {shown} itself, so the value given would be ignored; drop it, or "
                         f"run the exact configuration (--variants dt / traj / random / oracle keep the given "
                         f"fields)")
    return rc


def variant_label(name: str) -> str:
    """The table label of ``name`` (the name itself for an unregistered one, e.g. a sweep configuration)."""
    return VARIANTS[name].label if name in VARIANTS else name


def _scored(name: str):
    return lambda base: scorer_config(name, base)


register_variant("action_only", "policy_action_only", lambda base: base.replace(predictor="none"),
                 "DT w/o trajectory guidance (action-only)")
register_variant("traj", "policy_traj", lambda base: base.replace(predictor="none"),
                 "DT w/o refiner (trajectory-guided)")
register_variant("dt", "policy_traj", lambda base: base.replace(predictor="world_model"),  # dt_gym's default
                 "DT (trajectory-guided + world-model refiner)")
register_variant("dt_paper", "policy_traj", lambda base: RefinerConfig.paper(seed=base.seed),
                 "DT, the paper's refiner (AR(1) perturbations, plan agreement, argmax)")
register_variant("random", "policy_traj", lambda base: base.replace(predictor="none", rule="random"),
                 "traj + random candidate of the default's source")
register_variant("oracle", "policy_traj", lambda base: base.replace(predictor="oracle"),
                 "traj + oracle selection (true simulator rollouts)")
for _src, _label in (("perturb", "random AR(1)-perturbed candidate"), ("policy", "random policy sample"),
                     ("renoise", "random re-noised chunk")):
    register_variant(f"random_{_src}", "policy_traj",
                     lambda base, src=_src: preset(f"random_{src}", seed=base.seed), f"traj + {_label}")
for _name in SCORERS:  # the base's candidates, one score term alone
    register_variant(f"score_{_name}", "policy_traj", _scored(_name),
                     f"traj + default candidates, {_name} score alone")
