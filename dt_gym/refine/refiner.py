"""Search-predict-score refinement of action chunks (paper, Sec. "Action Refinement with a Trajectory World
Model"), with dt_gym's candidate sources, scores and acceptance rules (:class:`~dt_gym.refine.config.RefinerConfig`).

1. Search: the proposal (candidate 0) plus ``N - 1`` candidates from the configured source (the registry of
   :mod:`dt_gym.refine.sources`: AR(1) perturbations, policy samples, re-noised chunks, CEM, or one of yours),
   checked against the action bounds.
2. Predict: ONE batched world-model call for every candidate of every env (``encode`` once per observation,
   ``rollout`` on ``(B, N, H, A)``); ``cem`` repeats it once per round.
3. Score: the weighted sum of :mod:`dt_gym.refine.score`'s terms; accept with :func:`dt_gym.refine.select.select`.
   Under ``argmax`` the chosen chunk never scores worse than the proposal.

Selection baselines (``RefinerConfig.selection``): ``"world_model"`` (DT), ``"original"`` (no refinement),
``"random"`` (a uniformly random non-proposal candidate: shows whether the candidate source alone helps) and
``"oracle"`` (candidates scored by true simulator rollouts from a saved state: an upper bound on what a perfect
world model could give; needs an ``oracle`` callable, see :mod:`dt_gym.refine.oracle`).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from dt_gym.refine.config import RefinerConfig
from dt_gym.refine.sampler import ChunkSampler, checked_samples, sampler_name
from dt_gym.refine.score import weighted_scores
from dt_gym.refine.select import select
from dt_gym.refine.sources import SourceRequest, get_source
from dt_gym.seeding import randint

__all__ = ["RefinerConfig", "RefineResult", "TrajectoryRefiner", "check_plan", "DIAGNOSTIC_KEYS",
           "unbatch_diagnostics", "attach_verifier", "attach_reference"]

SCORE_TERMS = ("s_traj", "s_smooth", "s_consensus", "s_coherence", "s_value", "s_verifier", "s_reference")


@dataclass
class RefineResult:
    """Output of :meth:`TrajectoryRefiner.refine` (``B`` envs, ``N`` candidates), every tensor on one device."""

    actions: torch.Tensor  # (B, H, A) chosen chunks
    index: torch.Tensor  # (B,) chosen candidate (0 = the proposal)
    candidates: torch.Tensor  # (B, N, H, A)
    scores: torch.Tensor | None  # (B, N) total scores (None when nothing was scored)
    s_traj: torch.Tensor | None  # (B, N) plan agreement
    s_smooth: torch.Tensor | None  # (B, N)
    predicted: torch.Tensor | None  # (B, N, H, 7) predicted trajectories in B_t
    timing_ms: dict  # {"predict": ..., "total": ...}
    s_consensus: torch.Tensor | None = None  # (B, N)
    s_coherence: torch.Tensor | None = None  # (B, N)
    s_value: torch.Tensor | None = None  # (B, N) success-to-go estimates
    nonfinite: torch.Tensor | None = None  # (B,) candidates with non-finite predictions (fallback mode)
    s_verifier: torch.Tensor | None = None  # (B, N) the same-state verifier's logits
    s_reference: torch.Tensor | None = None  # (B, N) agreement with the reference policy's chunk
    extra: dict = field(default_factory=dict)

    @classmethod
    def concat(cls, results: list[RefineResult]) -> RefineResult:
        """The results of row-by-row refinements as one batch (tensors concatenated along ``B``, times summed)."""
        if len(results) == 1:
            return results[0]
        names = [f.name for f in dataclasses.fields(cls) if f.name not in ("timing_ms", "extra")]
        parts = {n: [getattr(r, n) for r in results] for n in names}
        merged = {n: None if any(v is None for v in vs) else torch.cat(vs) for n, vs in parts.items()}
        timing = {k: sum(r.timing_ms.get(k, 0.0) for r in results) for k in results[0].timing_ms}
        return cls(**merged, timing_ms=timing)

    def diagnostics(self, plan: torch.Tensor | None = None, proposal: torch.Tensor | None = None) -> dict:
        """The diagnostics schema every dt_gym refinement reports, as numpy arrays batched over the ``B`` envs.

        Keys (:data:`DIAGNOSTIC_KEYS`): ``index`` ``(B,)``; ``scores`` and each score term (``s_traj``,
        ``s_smooth``, ``s_consensus``, ``s_coherence``, ``s_value``) ``(B, N)``, ``gain`` ``(B,)`` (chosen score
        minus the proposal's; ``None`` for selections that score nothing or terms that are off); ``predicted``
        ``(B, N, H, 7)`` trajectories in ``B_t``; ``planned`` ``(B, H, 7)`` (the plan scored against, or ``None``);
        ``proposal`` ``(B, H, A)``; ``nonfinite`` ``(B,)``; ``timing_ms`` ``{"predict", "total"}``. This is the
        one conversion of refinement tensors to numpy (the Gymnasium border).
        """
        def np_(t):
            return None if t is None else t.detach().cpu().numpy()

        gain = None
        if self.scores is not None:
            rows = torch.arange(self.index.shape[0], device=self.scores.device)
            gain = self.scores[rows, self.index] - self.scores[:, 0]
        out = {"index": np_(self.index), "scores": np_(self.scores), "gain": np_(gain)}
        out.update({k: np_(getattr(self, k)) for k in SCORE_TERMS})
        out.update(predicted=np_(self.predicted), planned=np_(plan), proposal=np_(proposal),
                   nonfinite=np_(self.nonfinite), timing_ms=dict(self.timing_ms))
        return out


DIAGNOSTIC_KEYS = ("index", "scores", "gain", *SCORE_TERMS, "predicted", "planned", "proposal", "nonfinite",
                   "timing_ms")


def unbatch_diagnostics(diagnostics: dict, i: int = 0) -> dict:
    """Env ``i``'s entries of batched diagnostics (what the single-env wrapper puts in ``info["dt_refine"]``):
    same keys, ``index`` / ``nonfinite`` ints, ``gain`` a float, arrays without their batch axis."""
    out = {}
    for k, v in diagnostics.items():
        if k == "timing_ms" or v is None:
            out[k] = v
        elif k in ("index", "nonfinite"):
            out[k] = int(v[i])
        elif k == "gain":
            out[k] = float(v[i])
        else:
            out[k] = v[i]
    return out


def attach_verifier(world_model, verifier) -> None:
    """Give ``world_model`` a same-state verifier head (``RefinerConfig(w_verifier > 0)`` scores with it); it moves
    with the model (a registered submodule) but is not part of the world model's checkpoint."""
    if verifier is not None and not callable(verifier):
        raise TypeError(f"attach_verifier: expected a VerifierHead, got {type(verifier).__name__}")
    world_model.verifier = verifier


def attach_reference(refiner, reference) -> None:
    """Give ``refiner`` (a :class:`TrajectoryRefiner`) a reference policy for ``RefinerConfig(w_reference > 0)``:
    a callable ``obs -> (B, H, A)`` chunks in the env's action space, ``obs`` the batched world-model observation
    the refiner gets (camera views ``(B, Hi, Wi, 3)`` uint8, ``state`` ``(B, S)``), e.g.
    ``ModularCameraPolicy.from_pretrained(task="open_drawer").as_reference()``. ``None`` detaches it."""
    if reference is not None and not callable(reference):
        raise TypeError(f"attach_reference: expected a callable obs -> (B, H, A) chunks, got "
                        f"{type(reference).__name__}")
    refiner.reference = reference


def check_plan(plan: torch.Tensor, batch: int, horizon: int, tol: float) -> torch.Tensor:
    """Validate a ``(B, H, 7)`` planned trajectory; normalize quaternions within ``tol`` of unit norm."""
    if plan.shape != (batch, horizon, 7):
        raise ValueError(f"planned trajectory must be (B, H, 7) = {(batch, horizon, 7)}, got {tuple(plan.shape)}")
    if not torch.isfinite(plan).all():
        raise ValueError("planned trajectory contains NaN or inf")
    norm = plan[..., 3:].norm(dim=-1)
    if ((norm - 1).abs() > tol).any():
        raise ValueError(f"planned trajectory has quaternions far from unit norm (|q| in [{float(norm.min()):.3f}, "
                         f"{float(norm.max()):.3f}], tolerance {tol}); poses must be [x, y, z, qw, qx, qy, qz]")
    return torch.cat([plan[..., :3], plan[..., 3:] / norm[..., None]], dim=-1)


def _as_tensor(x, dtype=None, device=None) -> torch.Tensor:
    t = x if torch.is_tensor(x) else torch.as_tensor(np.asarray(x))
    return t.to(device=device, dtype=dtype)


class TrajectoryRefiner:
    """Refine ``(B, H, A)`` chunks with a trajectory world model (anything with ``encode`` / ``rollout``).

    Args:
        world_model: e.g. a :class:`dt_gym.models.world_models.TrajectoryWorldModel` or the analytical FK model;
            ``None`` is allowed for the ``original`` / ``random`` / ``oracle`` selections.
        config: :class:`RefinerConfig`.
        action_low, action_high: bounds candidates are clipped to (scalars or ``(A,)``).
        device: where candidates are drawn, scored and returned (default: the world model's ``device``, else CPU).
            Inputs on other devices are moved here; outputs stay here until :meth:`RefineResult.diagnostics`.
    """

    def __init__(self, world_model, config: RefinerConfig | None = None, action_low=-1.0, action_high=1.0,
                 device: str | torch.device | None = None):
        self.world_model = world_model
        self.config = cfg = config or RefinerConfig()
        if cfg.selection == "world_model" and world_model is None:
            raise ValueError("TrajectoryRefiner: selection='world_model' needs a world model")
        if cfg.w_value > 0 and cfg.selection == "world_model" and not getattr(world_model, "has_value_head", False):
            raise ValueError("RefinerConfig.w_value > 0 needs a world model with a value head (train-wm --value-head)")
        if device is None:
            device = getattr(world_model, "device", None) or "cpu"
        self.device = torch.device(device)
        self.low = _as_tensor(action_low, torch.float32, self.device)
        self.high = _as_tensor(action_high, torch.float32, self.device)
        self.generator = torch.Generator(device=self.device)
        if cfg.seed is not None:
            self.generator.manual_seed(cfg.seed)
        else:
            self.generator.seed()
        self.nonfinite_count = 0  # candidates whose prediction was non-finite (fallback mode), over the lifetime
        self.reference = None  # a reference policy for w_reference (attach_reference)
        self.margin = self._resolve_margin()

    def _resolve_margin(self) -> float:
        cfg = self.config
        if cfg.rule != "margin" or cfg.margin >= 0:
            return max(cfg.margin, 0.0)
        if cfg.selection == "oracle":
            return 0.0  # true rollouts have no prediction error to guard against
        error = getattr(self.world_model, "checkpoint_extra", {}).get("val_xyz_ade_m")
        if error is None:
            raise ValueError("rule='margin' with the default margin needs a world model that recorded its held-out "
                             "error (val_xyz_ade_m in its checkpoint); set RefinerConfig(margin=...) instead")
        # a prediction error of e metres moves every metre-valued score term by about e times its weight
        return float(error) * (cfg.lam + cfg.w_consensus)

    def reset(self, seed: int | None = None) -> None:
        """Reseed the candidate / sampling generator (e.g. per evaluation episode)."""
        self.generator.manual_seed(self.config.seed if seed is None else seed)

    # ------------------------------------------------------------------ search
    @torch.no_grad()
    def candidates(self, actions, plan=None, sampler: ChunkSampler | None = None, generators=None) -> torch.Tensor:
        """The search set ``(B, N, H, A)`` this config draws around ``(B, H, A)`` proposals (candidate 0 first);
        ``generators``: one per row (see :meth:`refine`), else the refiner's own."""
        actions = _as_tensor(actions, torch.float32, self.device)
        A = actions.shape[-1]
        low = self.low.expand(A) if self.low.dim() == 0 else self.low
        high = self.high.expand(A) if self.high.dim() == 0 else self.high
        plan = None if plan is None else _as_tensor(plan, torch.float32, self.device)
        return self._candidates(actions, plan, low, high, sampler, self._gen(generators, actions.shape[0]))

    def _gen(self, generators, B: int):
        """The generator(s) of a call: one per row if given (per-episode streams), else the refiner's own."""
        if generators is None:
            return self.generator
        generators = list(generators)
        if len(generators) != B:
            raise ValueError(f"refine: {len(generators)} generators for a batch of {B} chunks (one per row)")
        return generators

    def _request(self, actions, plan, low, high, sampler, gen) -> SourceRequest:
        return SourceRequest(actions, plan, self.config.num_candidates - 1, low, high, sampler, gen, self.config)

    def _candidates(self, actions, plan, low, high, sampler: ChunkSampler | None, gen) -> torch.Tensor:
        """The proposal plus ``N - 1`` candidates of the configured source (:mod:`dt_gym.refine.sources`), each
        checked (shape, numbers, bounds, finiteness: :func:`~dt_gym.refine.sampler.checked_samples`)."""
        cfg, N = self.config, self.config.num_candidates
        if N == 1:
            return actions[:, None].clone()
        src = get_source(cfg.source)
        extra = src.draw(self._request(actions, plan, low, high, sampler, gen))
        B, H, A = actions.shape
        who = f"sampler {sampler_name(sampler)!r}" if src.needs_sampler else f"candidate source {src.name!r}"
        extra, dropped = checked_samples(extra, (B, N - 1, H, A), low, high, sampler, cfg.nonfinite, self.device,
                                         what=who)
        if bool((dropped == N - 1).any()):  # every sample of a row was dropped: the proposal fills its place
            rows = dropped == N - 1
            extra[rows] = actions[rows][:, None].expand(-1, N - 1, -1, -1).clone()
        if bool(dropped.any()):
            self.nonfinite_count += int(dropped.sum())
            warnings.warn(f"refine: {who} returned {int(dropped.sum())} non-finite samples; they were dropped (count "
                          f"so far: {self.nonfinite_count})", RuntimeWarning, stacklevel=3)
        return torch.cat([actions[:, None], extra], dim=1)

    # ------------------------------------------------------------------ score
    def _score(self, cand, pred, plan, prev, valid, remainder, remainder_mask, ctx, reference=None) -> dict:
        if (self.config.w_value > 0 or self.config.w_verifier > 0) and ctx is None:
            raise ValueError("RefinerConfig.w_value / w_verifier > 0 need world-model predictions (not the oracle)")
        return weighted_scores(self.config, cand, pred, plan, prev, valid, remainder, remainder_mask,
                               value=lambda: self.world_model.value(ctx, cand),
                               verifier=lambda: self._verifier_scores(ctx, cand, pred), reference=reference)

    def _reference_chunks(self, obs) -> torch.Tensor | None:
        """The attached reference policy's ``(B, H, A)`` chunks for ``obs`` (None without ``w_reference``)."""
        if self.config.w_reference <= 0:
            return None
        if self.reference is None:
            raise ValueError("RefinerConfig.w_reference > 0 needs a reference policy attached to the refiner: "
                             "dt_gym.refine.refiner.attach_reference(refiner, ModularCameraPolicy.from_pretrained("
                             "task=...).as_reference()), or reference= on DreamTrajectoryPolicy.from_bundle")
        return _as_tensor(self.reference(obs), torch.float32, self.device)

    def _verifier_scores(self, ctx, cand: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
        """The attached same-state verifier's ``(B, N)`` logits (:func:`attach_verifier`)."""
        from dt_gym.models.world_models.verifier import verifier_features

        head = getattr(self.world_model, "verifier", None)
        if head is None:
            raise ValueError("RefinerConfig.w_verifier > 0 needs a verifier attached to the world model: "
                             "dt_gym.refine.refiner.attach_verifier(world_model, dt_gym.experiments.train_verifier"
                             ".load_verifier(DIR)), or --verifier DIR on dt-gym eval")
        B, N = cand.shape[:2]
        a_n = self.world_model.normalizer.normalize("actions", cand.reshape(B * N, *cand.shape[2:])).reshape(cand.shape)
        return head(verifier_features(ctx.vector.float(), a_n, pred.float(), ctx.ee_pose.float()))

    def _predict(self, obs, cand, oracle, ctx):
        if self.config.selection == "oracle":
            if oracle is None:
                raise ValueError("refine: selection='oracle' needs an oracle callable (simulator rollouts)")
            return _as_tensor(oracle(cand), torch.float32, self.device), None
        ctx = self.world_model.encode(obs) if ctx is None else ctx
        return _as_tensor(self.world_model.rollout(ctx, cand), torch.float32, self.device), ctx

    def _finite(self, pred: torch.Tensor) -> torch.Tensor:
        """``(B,)`` count of candidates with a non-finite prediction; raises unless ``nonfinite="fallback"``."""
        bad = (~torch.isfinite(pred)).flatten(2).any(-1)  # (B, N)
        count = bad.sum(1)
        if bool(bad.any()):
            total = int(count.sum())
            where = f"{total} of {bad.numel()} candidates (envs {torch.nonzero(count).flatten().tolist()})"
            if self.config.nonfinite == "raise":
                raise ValueError(f"refine: the trajectory predictor returned NaN/inf for {where}; check the world "
                                 f"model's weights and inputs, or set RefinerConfig(nonfinite='fallback') to execute "
                                 f"the proposal instead")
            self.nonfinite_count += total
            warnings.warn(f"refine: non-finite predictions for {where}; those envs execute their proposal "
                          f"(count so far: {self.nonfinite_count})", RuntimeWarning, stacklevel=3)
        return count

    # ------------------------------------------------------------------ refine
    @torch.no_grad()
    def refine(self, obs: Mapping, actions, plan=None, prev_action=None, prev_valid=None,
               oracle: Callable[[torch.Tensor], torch.Tensor] | None = None, sampler: ChunkSampler | None = None,
               remainder=None, remainder_mask=None, candidates=None, generators=None, active=None) -> RefineResult:
        """Pick, per env, the candidate the configured score and rule prefer.

        Args:
            obs: batched observation dict for the world model (its camera views ``(B, Hi, Wi, 3)`` uint8 and
                ``state`` ``(B, S)``); numpy or torch.
            actions: ``(B, H, A)`` proposed chunks in the env's action space.
            plan: ``(B, H, 7)`` planned trajectories in ``B_t`` (required when the score uses the plan).
            prev_action: ``(B, A)`` last executed actions for the smoothness join, or None.
            prev_valid: ``(B,)`` bool, which envs have a previous action (default: all, if prev_action is given).
            oracle: for selection="oracle": ``candidates (B, N, H, A) -> true trajectories (B, N, H, 7)``.
            sampler: a :class:`~dt_gym.refine.sampler.ChunkSampler` bound to ``obs`` (policy-drawn candidates).
            remainder: ``(B, R, A)`` the previous chunks' unexecuted actions (coherence), with ``remainder_mask``
                ``(B, R)`` marking the steps that exist.
            candidates: ``(B, N, H, A)`` a search set to score instead of drawing one (candidate 0 must be
                ``actions``), e.g. to compare several scorers on the same candidates (:meth:`candidates`).
            generators: ``B`` torch generators, one per row, for every random draw of this call (perturbations,
                CEM rounds, the random and softmax rules): each env's refinement then depends on its own episode's
                stream only (:mod:`dt_gym.seeding`). Default: the refiner's one generator for the whole batch.
            active: ``(B,)`` bool, the rows to refine (``RefinerConfig.refine_replans``: an episode past its first
                replans runs its proposal); the others keep candidate 0. A batch with no active row draws and scores
                nothing.

        Returns:
            a :class:`RefineResult` with every tensor on :attr:`device`.
        """
        cfg, dev = self.config, self.device
        t0 = time.perf_counter()
        actions = _as_tensor(actions, torch.float32, dev)
        if actions.dim() != 3:
            raise ValueError(f"refine: actions must be (B, H, A), got {tuple(actions.shape)}")
        if not torch.isfinite(actions).all():
            raise ValueError("refine: actions contain NaN or inf")
        B, H, A = actions.shape
        low = self.low.expand(A) if self.low.dim() == 0 else self.low
        high = self.high.expand(A) if self.high.dim() == 0 else self.high
        if low.shape[-1] != A or high.shape[-1] != A:
            raise ValueError(f"refine: action bounds have width {low.shape[-1]}, chunks have A={A}")
        if ((actions < low - 1e-5) | (actions > high + 1e-5)).any():
            raise ValueError("refine: actions lie outside the action bounds")

        def done(idx, cand, terms=None, pred=None, t_pred=0.0, nonfinite=None):
            chosen = cand[torch.arange(B, device=dev), idx]
            terms = terms or {}
            return RefineResult(chosen, idx, cand, terms.get("scores"), terms.get("s_traj"), terms.get("s_smooth"),
                                pred, {"predict": 1e3 * t_pred, "total": 1e3 * (time.perf_counter() - t0)},
                                terms.get("s_consensus"), terms.get("s_coherence"), terms.get("s_value"), nonfinite,
                                s_verifier=terms.get("s_verifier"), s_reference=terms.get("s_reference"))

        gen = self._gen(generators, B)
        if active is not None:
            active = torch.as_tensor(np.asarray(active, dtype=bool), device=dev)
            if active.shape != (B,):
                raise ValueError(f"refine: active must be ({B},) bools, got {tuple(active.shape)}")
        if cfg.selection == "original" or cfg.num_candidates == 1 or (active is not None and not active.any()):
            return done(torch.zeros(B, dtype=torch.long, device=dev), actions[:, None])
        if plan is not None:
            plan = check_plan(_as_tensor(plan, torch.float32, dev), B, H, cfg.quat_tolerance)
        elif cfg.needs_plan:
            raise ValueError(f"refine: selection={cfg.selection!r} scores plan agreement (lam={cfg.lam}) and needs a "
                             f"planned trajectory")
        if candidates is None:
            cand = self._candidates(actions, plan, low, high, sampler, gen)
        else:
            cand = _as_tensor(candidates, torch.float32, dev)
            if cand.dim() != 4 or cand.shape[0] != B or cand.shape[2:] != (H, A) or not torch.equal(cand[:, 0],
                                                                                                       actions):
                raise ValueError(f"refine: candidates must be (B={B}, N, {H}, {A}) with the proposal first, got "
                                 f"{tuple(cand.shape)}")
        N = cand.shape[1]
        keep = (lambda i: i) if active is None else (lambda i: torch.where(active, i, torch.zeros_like(i)))
        if cfg.selection == "random":
            return done(keep(randint(1, N, (B,), gen, device=dev)), cand)
        prev = None if prev_action is None else _as_tensor(prev_action, torch.float32, dev)
        valid = None if prev_valid is None else _as_tensor(prev_valid, torch.bool, dev)
        rem = None if remainder is None else _as_tensor(remainder, torch.float32, dev)
        rem_mask = None if remainder_mask is None else _as_tensor(remainder_mask, torch.bool, dev)
        t_pred, ctx = 0.0, None
        src = get_source(cfg.source)
        rounds = src.rounds(cfg) if src.rounds is not None else 1
        ref = self._reference_chunks(obs)  # one call per replan: the reference does not depend on the candidates
        for r in range(rounds):
            t1 = time.perf_counter()
            pred, ctx = self._predict(obs, cand, oracle, ctx)
            t_pred += time.perf_counter() - t1
            if pred.shape != (B, N, H, 7):
                raise ValueError(f"refine: trajectory predictor returned {tuple(pred.shape)}, expected {(B, N, H, 7)}")
            nonfinite = self._finite(pred)
            terms = self._score(cand, torch.nan_to_num(pred), plan, prev, valid, rem, rem_mask, ctx, ref)
            if r + 1 < rounds:  # an iterative source (cem) refits its search to the scores
                cand = src.refit(self._request(actions, plan, low, high, sampler, gen), cand, terms["scores"])
        idx = select(terms["scores"], cfg.rule, self.margin, cfg.temperature, gen)
        idx = torch.where(nonfinite > 0, torch.zeros_like(idx), idx)  # an unreliable prediction: keep the proposal
        return done(keep(idx), cand, terms, pred, t_pred, nonfinite)
