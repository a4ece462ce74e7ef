"""``RefinerConfig``: every refinement setting in one validated dataclass (the CLI's flags are generated from it).

A refinement is search -> predict -> score -> accept:

* **search** (``source``): the proposal plus ``N - 1`` candidates from ``"perturb"`` (the paper's AR(1) noise,
  optionally masked per action channel and scaled by the policy's own sample spread), ``"policy"`` (fresh samples
  of the policy itself), ``"renoise"`` (the proposal re-noised to flow time ``renoise_time`` and re-integrated: a
  local search on the policy's own manifold) or ``"cem"`` (a few cross-entropy rounds that move the chunk toward a
  higher score inside a trust region around the proposal);
* **predict** (``predictor``): one batched world-model call for all candidates (``"world_model"``), true
  simulator rollouts from the saved state (``"oracle"``, a baseline) or nothing (``"none"``: no refinement, or a
  random candidate under ``rule="random"``);
* **score**: ``lam * S_plan + (1 - lam) * eta * S_smooth + w_consensus * S_consensus + w_coherence * S_coherence
  + w_value * S_value + w_verifier * S_verifier + w_reference * S_reference`` (:mod:`dt_gym.refine.score`; the
  paper's objective is the first two terms);
* **accept** (``rule``): ``"argmax"`` (the paper's), ``"margin"`` (leave the proposal only when the winner beats
  it by more than ``margin``), ``"softmax"`` or ``"random"`` (a uniformly random candidate: the control that
  asks whether a score beats luck; it needs no predictor).

``selection`` is the pair's one-word name, kept for labels and old code: ``"world_model"`` (DT), ``"oracle"``,
``"original"`` (no refinement: ``predictor="none"``) and ``"random"``; ``RefinerConfig(selection=...)`` and
``from_dict`` of a config saved with it still work and set the two fields.

``RefinerConfig.paper()`` is the paper's rule (perturb, plan + smooth, argmax, N = 30, sigma 0.05, rho 0.9,
lambda 0.5, eta 1e-3). The dataclass defaults are dt_gym's default, chosen on validation seeds 300000+ of the ARX
LIFT OpenDrawer task (docs/results.md, "Making refinement help"): the proposal plus 7 fresh samples of the policy
(``source="policy"``, N = 8), scored by world-model consensus alone (the candidate whose predicted trajectory is
closest to the others'), argmax, the extra samples' action expert in bf16 where the device computes bf16
natively (``sample_precision="auto"``: as good on validation, never slower, faster over batched envs). It needs a
sampler (the policy itself); :meth:`RefinerConfig.without_sampler`
is the same scoring over the paper's perturbations, for upstream policies that cannot be sampled again.
"""

from __future__ import annotations

import dataclasses
import inspect
import numbers
from dataclasses import asdict, dataclass

from dt_gym.config_checks import check_numbers, check_range

__all__ = ["RefinerConfig", "SELECTIONS", "PREDICTORS", "SOURCES", "RULES"]

SELECTIONS = ("world_model", "original", "random", "oracle")  # the one-word names of (predictor, rule) pairs
PREDICTORS = ("world_model", "oracle", "none")
SOURCES = ("perturb", "policy", "renoise", "cem")  # the shipped ones; dt_gym.refine.sources.SOURCES has every one
RULES = ("argmax", "margin", "softmax", "random")
NONFINITE = ("raise", "fallback")


@dataclass
class RefinerConfig:
    predictor: str = "world_model"  # what predicts each candidate's trajectory: world_model | oracle (true
    # simulator rollouts) | none (no prediction: the proposal runs, or a random candidate under rule="random")
    source: str = "policy"  # candidates besides the proposal: perturb (paper) | policy | renoise | cem | any
    # registered with dt_gym.refine.sources.register_source
    num_candidates: int = 8  # N, including the proposal (paper: 30)
    sigma: float = 0.05  # marginal std of the AR(1) perturbations, normalized action units (paper: 0.05)
    rho: float = 0.9  # lag-one correlation of the perturbations along the horizon (paper: 0.9)
    perturb_dims: tuple[int, ...] = ()  # action channels perturb / cem may change (empty: all)
    sigma_from_samples: int = 0  # > 1: sigma times the per-step, per-channel std of this many policy samples
    renoise_time: float = 0.5  # flow time the proposal is re-noised to for source=renoise (1: a fresh sample)
    sample_steps: int = 0  # Euler steps of the extra policy samples (0: the policy's own K)
    sample_precision: str = "auto"  # the extra samples' action expert: fp32 | bf16 (a bf16 weight copy) | auto
    # (bf16 where the device has native bf16 matmuls: AMX / AVX-512 BF16 CPUs, bf16 GPUs; fp32 elsewhere)
    cem_iterations: int = 3  # rounds of source=cem (each one world-model call)
    cem_elites: int = 5  # candidates each cem round refits its mean and std to
    trust_region: float = 0.2  # cem candidates stay within this of the proposal per channel (normalized units)
    lam: float = 0.0  # lambda: weight of plan agreement vs smoothness (paper: 0.5)
    eta: float = 0.0  # eta: scale of the smoothness term (paper: 1e-3)
    w_consensus: float = 1.0  # weight of world-model consensus (-mean distance to the other predictions; paper: 0)
    w_coherence: float = 0.0  # weight of agreement with the previous chunk's unexecuted remainder
    w_value: float = 0.0  # weight of the world model's success-to-go estimate (needs a value head)
    w_verifier: float = 0.0  # weight of the same-state verifier's logits (needs one: dt-gym train-verifier)
    w_reference: float = 0.0  # weight of agreement with a reference policy's chunk (needs one: attach_reference)
    rot_weight: float = 0.1  # metres per radian of orientation error inside trajectory distances
    score_steps: int = 0  # score only the first this many waypoints / actions (0: all H)
    rule: str = "argmax"  # accept: argmax (paper) | margin | softmax | random (a random candidate, no predictor)
    margin: float = -1.0  # rule=margin: score gain needed to leave the proposal (< 0: the world model's error)
    temperature: float = 0.005  # rule=softmax: temperature in score units
    nonfinite: str = "raise"  # non-finite predictions: raise | fallback (execute the proposal, warn, count)
    refine_replans: int = 0  # refine an episode's first k replans only, later chunks run as proposed (0: all)
    seed: int | None = 0  # seed of the candidate / softmax generator (None: nondeterministic)
    quat_tolerance: float = 0.1  # plan quaternions with | |q| - 1 | <= tol are normalized, others rejected

    def __post_init__(self):
        if isinstance(self.perturb_dims, (str, bytes)) or not all(
                isinstance(d, numbers.Integral) and not isinstance(d, bool) for d in self.perturb_dims):
            raise ValueError(f"RefinerConfig.perturb_dims must be action channel indices (ints), got "
                             f"{self.perturb_dims!r}")
        self.perturb_dims = tuple(int(d) for d in self.perturb_dims)
        check_numbers(self)  # every number finite: a NaN weight would make every score NaN at run time
        from dt_gym.refine.sources import get_source

        get_source(self.source)  # a registered candidate source (dt_gym.refine.sources.register_source adds one)
        for name, allowed in (("predictor", PREDICTORS), ("rule", RULES),
                              ("nonfinite", NONFINITE), ("sample_precision", ("fp32", "bf16", "auto"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"RefinerConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("num_candidates", "cem_iterations", "cem_elites"):
            check_range(self, name, 1)
        for name in ("sigma_from_samples", "sample_steps", "score_steps", "refine_replans"):
            check_range(self, name, 0)
        for name in ("sigma", "eta", "rot_weight", "w_consensus", "w_coherence", "w_value", "w_verifier",
                     "w_reference", "trust_region"):
            check_range(self, name, 0)
        check_range(self, "rho", 0, 1, high_open=True)
        check_range(self, "lam", 0, 1)
        check_range(self, "renoise_time", 0, 1, low_open=True)
        check_range(self, "temperature", 0, low_open=True)
        check_range(self, "quat_tolerance", 0, 1, high_open=True)
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"RefinerConfig.seed must be None or an int >= 0, got {self.seed!r}")
        if self.sigma_from_samples == 1:
            raise ValueError("RefinerConfig.sigma_from_samples needs >= 2 samples for a spread (0 disables it)")
        if self.rule == "random" and self.predictor != "none":
            raise ValueError(f"RefinerConfig: rule='random' picks without predictions, so predictor="
                             f"{self.predictor!r} would be computed for nothing; set predictor='none'")
        if self.rule == "random" and self.num_candidates < 2:
            raise ValueError("RefinerConfig: rule='random' needs num_candidates >= 2")
        if self.source == "cem" and self.cem_elites >= self.num_candidates:  # cem's own setting
            raise ValueError(f"RefinerConfig: cem_elites ({self.cem_elites}) must be < num_candidates "
                             f"({self.num_candidates})")
        if any(d < 0 for d in self.perturb_dims):
            raise ValueError(f"RefinerConfig.perturb_dims must be action channel indices >= 0, got "
                             f"{self.perturb_dims}")

    @property
    def selection(self) -> str:
        """The one-word name of (predictor, rule): ``"world_model"``, ``"oracle"``, ``"random"`` or ``"original"``
        (no refinement)."""
        if self.rule == "random":
            return "random"
        return "original" if self.predictor == "none" else self.predictor

    @property
    def needs_sampler(self) -> bool:
        """Whether refinement draws from the policy itself (a sampler must be bound)."""
        if self.selection == "original":
            return False
        from dt_gym.refine.sources import get_source

        src = get_source(self.source)
        return src.needs_sampler or (src.uses_sample_spread and self.sigma_from_samples > 1)

    @property
    def needs_plan(self) -> bool:
        """Whether the score compares predictions with a planned trajectory."""
        return self.predictor in ("world_model", "oracle") and self.lam > 0

    def replace(self, **changes) -> RefinerConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["perturb_dims"] = list(self.perturb_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RefinerConfig:
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)} - {"selection"})  # selection: legacy
        if unknown:
            raise ValueError(f"RefinerConfig.from_dict: unknown fields {unknown}")
        return cls(**d)

    @classmethod
    def without_sampler(cls, **changes) -> RefinerConfig:
        """The default's consensus scoring over candidates that need no policy call: the proposal plus the
        paper's 29 AR(1) perturbations (what the wrappers use when given no ``sampler``)."""
        return cls(**{"source": "perturb", "num_candidates": 30, **changes})

    @classmethod
    def for_sampler(cls, has_sampler: bool) -> RefinerConfig:
        """The wrappers' default: dt_gym's default when the upstream policy can be sampled again, else
        :meth:`without_sampler`."""
        return cls() if has_sampler else cls.without_sampler()

    @classmethod
    def paper(cls, **changes) -> RefinerConfig:
        """The paper's rule: N = 30 AR(1) perturbations (sigma 0.05, rho 0.9) of the proposal, scored by
        ``0.5 * S_traj + 0.5 * 1e-3 * S_smooth``, argmax (Sec. "Action Refinement with a Trajectory World
        Model")."""
        base = cls(predictor="world_model", source="perturb", num_candidates=30, sigma=0.05, rho=0.9, lam=0.5,
                   eta=1e-3, w_consensus=0.0, w_coherence=0.0, w_value=0.0, w_verifier=0.0, w_reference=0.0,
                   score_steps=0, rule="argmax", perturb_dims=(), sigma_from_samples=0)
        return base.replace(**changes)


def _legacy_selection(selection: str, fields: dict) -> dict:
    """``predictor`` and ``rule`` for an old ``selection`` name (a random rule is kept only by ``"random"``)."""
    if selection not in SELECTIONS:
        raise ValueError(f"RefinerConfig.selection must be one of {SELECTIONS}, got {selection!r}")
    rule = fields.get("rule", "argmax")
    if selection == "random":
        return {"predictor": "none", "rule": "random"}
    return {"predictor": "none" if selection == "original" else selection,
            "rule": "argmax" if rule == "random" else rule}


_dataclass_init = RefinerConfig.__init__


def _init(self, *args, selection: str | None = None, **fields):
    if selection is not None:  # the old one-word axis: set the two fields it names
        fields.update(_legacy_selection(selection, fields))
    _dataclass_init(self, *args, **fields)


_init.__doc__ = _dataclass_init.__doc__
_init.__signature__ = inspect.signature(_dataclass_init)
RefinerConfig.__init__ = _init
