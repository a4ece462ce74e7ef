"""Search-predict-score refinement of an action chunk against a planned trajectory (paper, Sec. "Action
Refinement with a Trajectory World Model").

1. Search: the proposed chunk plus ``N - 1`` AR(1) perturbations, clipped to the action bounds
   (:func:`dt_gym.refine.perturb.make_candidates`); candidate 0 is the proposal itself.
2. Predict: ONE batched world-model call for every candidate of every env: ``encode`` once per observation,
   ``rollout`` on ``(B, N, H, A)``.
3. Score: ``lambda * S_traj + (1 - lambda) * eta * S_smooth`` (:mod:`dt_gym.refine.score`) and take the argmax.
   Because the proposal is candidate 0, the chosen chunk never scores worse than it.

Selection baselines (``RefinerConfig.selection``): ``"world_model"`` (DT), ``"original"`` (no refinement),
``"random"`` (a uniformly random *perturbed* candidate: shows whether noise injection alone helps) and
``"oracle"`` (candidates scored by true simulator rollouts from a saved state: an upper bound on what a perfect
world model could give; needs an ``oracle`` callable, see :mod:`dt_gym.refine.oracle`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import numpy as np
import torch

from dt_gym.refine.perturb import make_candidates
from dt_gym.refine.score import combined_score, smoothness, trajectory_agreement

__all__ = ["RefinerConfig", "RefineResult", "TrajectoryRefiner", "check_plan", "DIAGNOSTIC_KEYS",
           "unbatch_diagnostics"]

SELECTIONS = ("world_model", "original", "random", "oracle")


@dataclass
class RefinerConfig:
    num_candidates: int = 30  # N, including the unperturbed proposal (paper: 30)
    sigma: float = 0.05  # marginal std of the AR(1) perturbations, normalized action units (paper: 0.05)
    rho: float = 0.9  # lag-one correlation of the perturbations along the horizon (paper: 0.9)
    lam: float = 0.5  # lambda: weight of trajectory agreement vs smoothness (paper: 0.5)
    eta: float = 1e-3  # eta: scale of the smoothness term (paper: 1e-3)
    rot_weight: float = 0.1  # metres per radian of orientation error inside S_traj
    selection: str = "world_model"  # world_model | original | random | oracle
    seed: int | None = 0  # seed of the perturbation generator (None: nondeterministic)
    quat_tolerance: float = 0.1  # plan quaternions with | |q| - 1 | <= tol are normalized, others rejected

    def __post_init__(self):
        if self.num_candidates < 1:
            raise ValueError(f"RefinerConfig.num_candidates must be >= 1, got {self.num_candidates}")
        if self.sigma < 0 or not 0 <= self.rho < 1:
            raise ValueError(f"RefinerConfig: need sigma >= 0 and 0 <= rho < 1, got {self.sigma}, {self.rho}")
        if not 0 <= self.lam <= 1 or self.eta < 0 or self.rot_weight < 0:
            raise ValueError("RefinerConfig: need 0 <= lam <= 1, eta >= 0, rot_weight >= 0")
        if self.selection not in SELECTIONS:
            raise ValueError(f"RefinerConfig.selection must be one of {SELECTIONS}, got {self.selection!r}")
        if self.selection == "random" and self.num_candidates < 2:
            raise ValueError("RefinerConfig: selection='random' needs num_candidates >= 2")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class RefineResult:
    """Output of :meth:`TrajectoryRefiner.refine` (``B`` envs, ``N`` candidates)."""

    actions: torch.Tensor  # (B, H, A) chosen chunks
    index: torch.Tensor  # (B,) chosen candidate (0 = the proposal)
    candidates: torch.Tensor  # (B, N, H, A)
    scores: torch.Tensor | None  # (B, N) combined scores (None for "original" / "random")
    s_traj: torch.Tensor | None  # (B, N)
    s_smooth: torch.Tensor | None  # (B, N)
    predicted: torch.Tensor | None  # (B, N, H, 7) predicted trajectories in B_t
    timing_ms: dict  # {"predict": ..., "total": ...}

    def diagnostics(self, plan: torch.Tensor | None = None, proposal: torch.Tensor | None = None) -> dict:
        """The diagnostics schema every dt_gym refinement reports, as numpy arrays batched over the ``B`` envs.

        Keys (see :data:`DIAGNOSTIC_KEYS`): ``index`` ``(B,)``; ``scores``, ``s_traj``, ``s_smooth`` ``(B, N)`` and
        ``gain`` ``(B,)`` (chosen score minus the proposal's; all ``None`` for selections that score nothing);
        ``predicted`` ``(B, N, H, 7)`` trajectories in ``B_t`` (``None`` unless predicted); ``planned``
        ``(B, H, 7)`` (the plan scored against, or ``None``); ``proposal`` ``(B, H, A)`` (the chunk before
        refinement, or ``None``); ``timing_ms`` ``{"predict", "total"}``. This is the one conversion of
        refinement tensors to numpy (the Gymnasium border).
        """
        def np_(t):
            return None if t is None else t.detach().cpu().numpy()

        gain = None
        if self.scores is not None:
            rows = torch.arange(self.index.shape[0], device=self.scores.device)
            gain = self.scores[rows, self.index] - self.scores[:, 0]
        return {"index": np_(self.index), "scores": np_(self.scores), "s_traj": np_(self.s_traj),
                "s_smooth": np_(self.s_smooth), "gain": np_(gain), "predicted": np_(self.predicted),
                "planned": np_(plan), "proposal": np_(proposal), "timing_ms": dict(self.timing_ms)}


DIAGNOSTIC_KEYS = ("index", "scores", "s_traj", "s_smooth", "gain", "predicted", "planned", "proposal", "timing_ms")


def unbatch_diagnostics(diagnostics: dict, i: int = 0) -> dict:
    """Env ``i``'s entries of batched diagnostics (what the single-env wrapper puts in ``info["dt_refine"]``):
    same keys, ``index`` an int, ``gain`` a float, arrays without their batch axis."""
    out = {}
    for k, v in diagnostics.items():
        if k == "timing_ms" or v is None:
            out[k] = v
        elif k == "index":
            out[k] = int(v[i])
        elif k == "gain":
            out[k] = float(v[i])
        else:
            out[k] = v[i]
    return out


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
        world_model: e.g. :class:`dt_gym.models.world_models.TrajectoryWorldModel` or the analytical FK model;
            ``None`` is allowed for the ``original`` / ``random`` / ``oracle`` selections.
        config: :class:`RefinerConfig`.
        action_low, action_high: bounds perturbed candidates are clipped to (scalars or ``(A,)``).
        device: where candidates are drawn, scored and returned (default: the world model's ``device``, else CPU).
            Inputs on other devices are moved here; outputs stay here until :meth:`RefineResult.diagnostics`.
    """

    def __init__(self, world_model, config: RefinerConfig | None = None, action_low=-1.0, action_high=1.0,
                 device: str | torch.device | None = None):
        self.world_model = world_model
        self.config = config or RefinerConfig()
        if self.config.selection == "world_model" and world_model is None:
            raise ValueError("TrajectoryRefiner: selection='world_model' needs a world model")
        if device is None:
            device = getattr(world_model, "device", None) or "cpu"
        self.device = torch.device(device)
        self.low = _as_tensor(action_low, torch.float32, self.device)
        self.high = _as_tensor(action_high, torch.float32, self.device)
        self.generator = torch.Generator(device=self.device)
        if self.config.seed is not None:
            self.generator.manual_seed(self.config.seed)
        else:
            self.generator.seed()

    def reset(self, seed: int | None = None) -> None:
        """Reseed the perturbation generator (e.g. per evaluation episode)."""
        self.generator.manual_seed(self.config.seed if seed is None else seed)

    @torch.no_grad()
    def refine(self, obs: Mapping, actions, plan=None, prev_action=None, prev_valid=None,
               oracle: Callable[[torch.Tensor], torch.Tensor] | None = None) -> RefineResult:
        """Pick the candidate whose predicted trajectory best matches ``plan``.

        Args:
            obs: batched observation dict for the world model (``head_rgb``/``wrist_rgb`` ``(B, Hi, Wi, 3)``
                uint8, ``state`` ``(B, S)``); numpy or torch.
            actions: ``(B, H, A)`` proposed chunks in the env's action space.
            plan: ``(B, H, 7)`` planned trajectories in ``B_t`` (required unless selection is original/random).
            prev_action: ``(B, A)`` last executed actions for the smoothness join, or None.
            prev_valid: ``(B,)`` bool, which envs have a previous action (default: all, if prev_action is given).
            oracle: for selection="oracle": ``candidates (B, N, H, A) -> true trajectories (B, N, H, 7)``.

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
        cand = make_candidates(actions, cfg.num_candidates, cfg.sigma, cfg.rho, low, high, self.generator)
        N = cand.shape[1]
        if cfg.selection == "original" or N == 1:
            idx = torch.zeros(B, dtype=torch.long, device=dev)
            return RefineResult(actions, idx, cand, None, None, None, None,
                                {"predict": 0.0, "total": 1e3 * (time.perf_counter() - t0)})
        if cfg.selection == "random":
            idx = torch.randint(1, N, (B,), generator=self.generator, device=dev)
            return RefineResult(cand[torch.arange(B, device=dev), idx], idx, cand, None, None, None, None,
                                {"predict": 0.0, "total": 1e3 * (time.perf_counter() - t0)})
        if plan is None:
            raise ValueError(f"refine: selection={cfg.selection!r} needs a planned trajectory")
        plan = check_plan(_as_tensor(plan, torch.float32, dev), B, H, cfg.quat_tolerance)
        t1 = time.perf_counter()
        if cfg.selection == "oracle":
            if oracle is None:
                raise ValueError("refine: selection='oracle' needs an oracle callable (simulator rollouts)")
            pred = _as_tensor(oracle(cand), torch.float32, dev)
        else:
            ctx = self.world_model.encode(obs)
            pred = _as_tensor(self.world_model.rollout(ctx, cand), torch.float32, dev)
        if pred.shape != (B, N, H, 7):
            raise ValueError(f"refine: trajectory predictor returned {tuple(pred.shape)}, expected {(B, N, H, 7)}")
        t_pred = time.perf_counter() - t1
        s_traj = trajectory_agreement(pred, plan, cfg.rot_weight)
        prev = None if prev_action is None else _as_tensor(prev_action, torch.float32, dev)
        valid = None if prev_valid is None else _as_tensor(prev_valid, torch.bool, dev)
        s_smooth = smoothness(cand, prev, valid)
        scores = combined_score(s_traj, s_smooth, cfg.lam, cfg.eta)
        idx = scores.argmax(dim=1)
        chosen = cand[torch.arange(B, device=dev), idx]
        return RefineResult(chosen, idx, cand, scores, s_traj, s_smooth, pred,
                            {"predict": 1e3 * t_pred, "total": 1e3 * (time.perf_counter() - t0)})
