"""Candidate scores (all ``(B, N)``, higher is better): the paper's plan agreement and smoothness, and dt_gym's
world-model consensus and chunk coherence (the value score is the world model's own head).

The paper's refinement objective (Eq. refinement_objective) is

    a* = argmax_a  lambda * S_traj(a) + (1 - lambda) * eta * S_smooth(a),      lambda = 0.5, eta = 1e-3,

and leaves S_traj and S_smooth to its supplement. dt_gym defines them as follows (both are <= 0, higher is
better, so the argmax picks the best agreement):

    S_traj(a)   = -(1/H) * sum_h [ ||p~_h(a) - p^_h||_2  +  w_rot * theta(q~_h(a), q^_h) ]
    S_smooth(a) = -(1/H) * [ ||a_0 - a_prev||_2^2 + sum_{h=1}^{H-1} ||a_h - a_{h-1}||_2^2 ]

where ``p~, q~`` is the world model's predicted trajectory of candidate ``a``, ``p^, q^`` the planned one (both in
``B_t``), ``theta`` the geodesic angle (radians) between unit quaternions, ``w_rot`` converts radians to metres
(default 0.1 m/rad: a 10-degree error weighs like 17 mm), and ``a_prev`` is the last executed action (the join
with the previous chunk; the first term is dropped when there is none). Actions are in the env's normalized
units. S_traj is in metres.

dt_gym adds two scores for candidate sets drawn from the policy itself:

    S_consensus(a_i) = -(1/(N-1)) * sum_{j != i} d(tau~(a_i), tau~(a_j))        (medoid of the predictions)
    S_coherence(a)   = -(1/R) * sum_{h<R} ||a_h - r_h||_2^2                       (BID-style backward coherence)

with ``d`` the same per-waypoint distance as ``S_traj`` and ``r`` the previous chunk's ``R`` unexecuted actions.
The consensus candidate is the one whose predicted outcome the others agree with most: with policy samples it
picks the policy's typical behaviour as the world model sees it, not a sample's noise.

A reference policy (any callable from the observation to an ``(B, H, A)`` chunk, e.g. a small camera policy
trained on expert demos: :meth:`dt_gym.modular_policy.ModularCameraPolicy.as_reference`) scores by

    S_reference(a) = -(1/(H*A)) * sum_h ||a_h - r_h||_2^2                          (RoboMonkey-style reference)

with ``r`` its chunk at the same observation, in the env's action units: the candidate closest to what the
reference would do. The scripted expert's chunk ranks a state's candidates this way well (docs/results.md, "A
same-state verifier"); a learned reference makes that label deployable (it reads cameras, not the simulator).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from dt_gym.geometry_torch import quat_angle, quat_normalize

__all__ = ["trajectory_agreement", "trajectory_distance", "smoothness", "consensus", "coherence",
           "reference_agreement", "combined_score", "weighted_scores"]


def trajectory_distance(a: torch.Tensor, b: torch.Tensor, rot_weight: float = 0.1,
                        steps: int = 0) -> torch.Tensor:
    """Mean per-waypoint ``||p_a - p_b|| + w_rot * angle(q_a, q_b)`` over the last two axes ``(..., H, 7)``
    (broadcasting), restricted to the first ``steps`` waypoints when ``steps > 0``."""
    if steps:
        a, b = a[..., :steps, :], b[..., :steps, :]
    pos = (a[..., :3] - b[..., :3]).norm(dim=-1)
    rot = quat_angle(quat_normalize(a[..., 3:]), quat_normalize(b[..., 3:]))
    return (pos + rot_weight * rot).mean(-1)


def consensus(predicted: torch.Tensor, rot_weight: float = 0.1, steps: int = 0) -> torch.Tensor:
    """``S_consensus``: ``(B, N, H, 7)`` predictions -> ``(B, N)`` minus the mean distance of each prediction to
    the others (metres, <= 0; the medoid scores highest). ``N = 1`` gives zeros."""
    if predicted.dim() != 4 or predicted.shape[-1] != 7:
        raise ValueError(f"consensus: predicted must be (B, N, H, 7), got {tuple(predicted.shape)}")
    N = predicted.shape[1]
    if N < 2:
        return predicted.new_zeros(predicted.shape[:2])
    d = trajectory_distance(predicted[:, :, None], predicted[:, None, :], rot_weight, steps)  # (B, N, N)
    return -d.sum(-1) / (N - 1)


def coherence(candidates: torch.Tensor, remainder: torch.Tensor | None, mask: torch.Tensor | None = None
              ) -> torch.Tensor:
    """``S_coherence``: ``(B, N, H, A)`` candidates vs the previous chunks' unexecuted actions ``(B, R, A)`` ->
    ``(B, N)`` (<= 0), the mean over the ``R`` aligned steps (step ``h`` of the remainder is step ``h`` of the new
    chunk). ``mask`` ``(B, R)`` marks the remainder steps that exist; envs without any score 0."""
    if candidates.dim() != 4:
        raise ValueError(f"coherence: candidates must be (B, N, H, A), got {tuple(candidates.shape)}")
    if remainder is None or remainder.shape[1] == 0:
        return candidates.new_zeros(candidates.shape[:2])
    B, R, A = remainder.shape
    if B != candidates.shape[0] or A != candidates.shape[-1] or R > candidates.shape[2]:
        raise ValueError(f"coherence: remainder must be (B={candidates.shape[0]}, R <= {candidates.shape[2]}, "
                         f"A={candidates.shape[-1]}), got {tuple(remainder.shape)}")
    m = torch.ones(B, R, dtype=candidates.dtype, device=candidates.device) if mask is None else mask.to(candidates)
    sq = (candidates[:, :, :R] - remainder[:, None]).pow(2).sum(-1)  # (B, N, R)
    return -(sq * m[:, None]).sum(-1) / m.sum(-1, keepdim=True).clamp_min(1.0)


def reference_agreement(candidates: torch.Tensor, reference: torch.Tensor, steps: int = 0) -> torch.Tensor:
    """``S_reference``: ``(B, N, H, A)`` candidates vs a reference policy's ``(B, H, A)`` chunks -> ``(B, N)``
    minus the mean squared action difference (env action units, <= 0), over the first ``steps`` steps when
    ``steps > 0``."""
    if candidates.dim() != 4:
        raise ValueError(f"reference_agreement: candidates must be (B, N, H, A), got {tuple(candidates.shape)}")
    B, _, H, A = candidates.shape
    if tuple(reference.shape) != (B, H, A):
        raise ValueError(f"reference_agreement: the reference chunk must be (B, H, A) = {(B, H, A)} like the "
                         f"candidates, got {tuple(reference.shape)}")
    if not torch.isfinite(reference).all():
        raise ValueError("reference_agreement: the reference policy's chunk contains NaN or inf")
    k = steps or H
    return -(candidates[:, :, :k] - reference[:, None, :k].to(candidates)).pow(2).mean((-1, -2))


def trajectory_agreement(predicted: torch.Tensor, planned: torch.Tensor, rot_weight: float = 0.1,
                         valid: torch.Tensor | None = None) -> torch.Tensor:
    """``S_traj``: ``(B, N, H, 7)`` predictions vs the ``(B, H, 7)`` plan -> ``(B, N)`` scores (metres, <= 0).

    ``valid`` (``(B, H)`` bool) restricts the mean to planned waypoints that exist.
    """
    if predicted.dim() != 4 or predicted.shape[-1] != 7:
        raise ValueError(f"trajectory_agreement: predicted must be (B, N, H, 7), got {tuple(predicted.shape)}")
    if planned.shape != (predicted.shape[0], predicted.shape[2], 7):
        raise ValueError(f"trajectory_agreement: planned must be {(predicted.shape[0], predicted.shape[2], 7)}, "
                         f"got {tuple(planned.shape)}")
    plan = planned[:, None]
    pos_err = (predicted[..., :3] - plan[..., :3]).norm(dim=-1)  # (B, N, H)
    rot_err = quat_angle(quat_normalize(predicted[..., 3:]), quat_normalize(plan[..., 3:]))
    per_step = pos_err + rot_weight * rot_err
    if valid is None:
        return -per_step.mean(-1)
    w = valid[:, None].to(per_step.dtype)
    return -(per_step * w).sum(-1) / w.sum(-1).clamp_min(1.0)


def smoothness(candidates: torch.Tensor, prev_action: torch.Tensor | None = None,
               prev_valid: torch.Tensor | None = None) -> torch.Tensor:
    """``S_smooth``: ``(B, N, H, A)`` candidates (and ``(B, A)`` last executed actions) -> ``(B, N)`` (<= 0).

    ``prev_valid`` (``(B,)`` bool) marks envs that have a previous action (a fresh episode has none).
    """
    if candidates.dim() != 4:
        raise ValueError(f"smoothness: candidates must be (B, N, H, A), got {tuple(candidates.shape)}")
    H = candidates.shape[2]
    jumps = (candidates[:, :, 1:] - candidates[:, :, :-1]).pow(2).sum((-1, -2))
    if prev_action is not None:
        if prev_action.shape != (candidates.shape[0], candidates.shape[-1]):
            raise ValueError(f"smoothness: prev_action must be {(candidates.shape[0], candidates.shape[-1])}, "
                             f"got {tuple(prev_action.shape)}")
        join = (candidates[:, :, 0] - prev_action[:, None]).pow(2).sum(-1)
        if prev_valid is not None:
            join = join * prev_valid[:, None].to(join.dtype)
        jumps = jumps + join
    return -jumps / H


def combined_score(s_traj: torch.Tensor, s_smooth: torch.Tensor, lam: float = 0.5, eta: float = 1e-3) -> torch.Tensor:
    """``lambda * S_traj + (1 - lambda) * eta * S_smooth`` (paper Eq. refinement_objective)."""
    return lam * s_traj + (1.0 - lam) * eta * s_smooth


def weighted_scores(cfg, cand: torch.Tensor, pred: torch.Tensor, plan: torch.Tensor | None = None,
                    prev: torch.Tensor | None = None, valid: torch.Tensor | None = None,
                    remainder: torch.Tensor | None = None, remainder_mask: torch.Tensor | None = None,
                    value: torch.Tensor | Callable[[], torch.Tensor] | None = None,
                    verifier: torch.Tensor | Callable[[], torch.Tensor] | None = None,
                    reference: torch.Tensor | Callable[[], torch.Tensor] | None = None) -> dict:
    """The refiner's objective for a :class:`~dt_gym.refine.config.RefinerConfig` ``cfg``: ``(B, N, H, A)``
    candidates and their ``(B, N, H, 7)`` predicted trajectories -> ``{"scores": (B, N), "s_traj", "s_smooth",
    "s_consensus", "s_coherence", "s_value", "s_verifier", "s_reference"}`` (a term is None when its weight is zero).

    ``scores = lam * S_traj + (1 - lam) * eta * S_smooth + w_consensus * S_consensus + w_coherence * S_coherence
    + w_value * V + w_verifier * S_verifier + w_reference * S_reference`` (the first two: paper Eq.
    refinement_objective), with ``S_traj``, ``S_consensus`` and ``S_reference`` over the first ``cfg.score_steps``
    waypoints / actions (0: all). ``reference``: a reference policy's ``(B, H, A)`` chunks or a callable computing
    them, called only when ``w_reference > 0``. ``value`` is the world model's ``(B, N)``
    success-to-go estimate or a callable computing it, called only when ``w_value > 0``; ``verifier`` the same-state
    verifier's ``(B, N)`` logits (:mod:`dt_gym.models.world_models.verifier`), called only when
    ``w_verifier > 0``. The refiner and the offline re-scorer
    (:mod:`dt_gym.experiments.rescore`) both score through here, so they cannot drift apart.
    """
    k = cfg.score_steps
    terms = {"s_traj": None, "s_consensus": None, "s_coherence": None, "s_value": None, "s_verifier": None,
             "s_reference": None}
    pred_k, cand_k = (pred[:, :, :k], cand[:, :, :k]) if k else (pred, cand)
    total = torch.zeros(cand.shape[:2], device=cand.device)
    if cfg.lam > 0 and plan is not None:
        terms["s_traj"] = trajectory_agreement(pred_k, plan[:, :k] if k else plan, cfg.rot_weight)
        total = total + cfg.lam * terms["s_traj"]
    terms["s_smooth"] = smoothness(cand_k, prev, valid)
    total = total + (1.0 - cfg.lam) * cfg.eta * terms["s_smooth"]
    if cfg.w_consensus > 0:
        terms["s_consensus"] = consensus(pred_k, cfg.rot_weight)
        total = total + cfg.w_consensus * terms["s_consensus"]
    if cfg.w_coherence > 0:
        terms["s_coherence"] = coherence(cand, remainder, remainder_mask)
        total = total + cfg.w_coherence * terms["s_coherence"]
    if cfg.w_value > 0:
        if value is None:
            raise ValueError("RefinerConfig.w_value > 0 needs the world model's value estimates")
        v = value() if callable(value) else value
        terms["s_value"] = torch.as_tensor(v, dtype=torch.float32, device=cand.device)
        total = total + cfg.w_value * terms["s_value"]
    if getattr(cfg, "w_verifier", 0.0) > 0:
        if verifier is None:
            raise ValueError("RefinerConfig.w_verifier > 0 needs a same-state verifier (dt-gym train-verifier)")
        v = verifier() if callable(verifier) else verifier
        terms["s_verifier"] = torch.as_tensor(v, dtype=torch.float32, device=cand.device)
        total = total + cfg.w_verifier * terms["s_verifier"]
    if getattr(cfg, "w_reference", 0.0) > 0:
        if reference is None:
            raise ValueError("RefinerConfig.w_reference > 0 needs a reference policy: dt_gym.refine.refiner."
                             "attach_reference(refiner, ModularCameraPolicy.from_pretrained(task=...).as_reference())")
        r = reference() if callable(reference) else reference
        terms["s_reference"] = reference_agreement(cand, torch.as_tensor(r, dtype=torch.float32, device=cand.device),
                                                   k)
        total = total + cfg.w_reference * terms["s_reference"]
    terms["scores"] = total
    return terms
