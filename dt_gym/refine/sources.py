"""Candidate sources: where the ``N - 1`` candidates beside the proposal come from (``RefinerConfig.source``).

One registry, one function per source. A source is ``draw(request) -> (B, N - 1, H, A)`` chunks in the env's
action space (the refiner checks and clips them), declaring whether it needs a sampler of the policy itself and,
for iterative sources, how to refit the search after each predict-score round. Adding a source is one function
and one :func:`register_source` call::

    from dt_gym.refine.sources import register_source

    def mirrored(req):  # the proposal with its actions negated, N - 1 times
        return (-req.actions)[:, None].expand(-1, req.n, -1, -1)

    register_source("mirrored", mirrored)
    RefinerConfig(source="mirrored")          # runs through the policy, both wrappers and dt-gym eval

Shipped: ``perturb`` (the paper's AR(1) noise, :mod:`dt_gym.refine.perturb`, optionally masked per channel and
scaled by the policy's sample spread), ``policy`` (fresh policy samples), ``renoise`` (the proposal re-noised to
flow time ``renoise_time`` and re-integrated) and ``cem`` (cross-entropy rounds inside a trust region).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from dt_gym.refine.perturb import ar1_noise, make_candidates
from dt_gym.refine.sampler import checked_samples

__all__ = ["CandidateSource", "SourceRequest", "SOURCES", "register_source", "get_source"]


@dataclass
class SourceRequest:
    """What a source gets: the proposals, the plan, how many candidates, the bounds, the sampler, the randomness."""

    actions: torch.Tensor  # (B, H, A) proposals
    plan: torch.Tensor | None  # (B, H, 7) their planned trajectories in B_t, or None
    n: int  # candidates to draw per env (N - 1)
    low: torch.Tensor  # (A,) action bounds
    high: torch.Tensor
    sampler: object | None  # a ChunkSampler bound to this batch (sources with needs_sampler)
    generator: object  # torch.Generator, or one per row (dt_gym.seeding): every random draw goes through it
    config: object  # the RefinerConfig

    def require_sampler(self):
        if self.sampler is None:
            raise ValueError(f"RefinerConfig(source={self.config.source!r}) draws from the policy itself: pass "
                             f"sampler=... (DreamTrajectoryPolicy binds its own; wrappers take sampler=fn(obs, n) -> "
                             f"(n, H, A))")
        return self.sampler


@dataclass(frozen=True)
class CandidateSource:
    """A registered source (see the module docstring)."""

    name: str
    draw: Callable[[SourceRequest], torch.Tensor]
    needs_sampler: bool = False
    # iterative sources: (config) -> rounds of predict + score, and (request, candidates, scores) -> next candidates
    rounds: Callable[[object], int] | None = None
    refit: Callable[[SourceRequest, torch.Tensor, torch.Tensor], torch.Tensor] | None = None
    # whether the config's sigma_from_samples (a policy-sample spread) makes it need a sampler too
    uses_sample_spread: bool = False


SOURCES: dict[str, CandidateSource] = {}


def register_source(name: str, draw: Callable[[SourceRequest], torch.Tensor], needs_sampler: bool = False,
                    rounds: Callable | None = None, refit: Callable | None = None,
                    uses_sample_spread: bool = False) -> CandidateSource:
    """Add (or replace) the source ``name``; returns it."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register_source: a source name must be an identifier, got {name!r}")
    if not callable(draw) or (refit is not None and rounds is None):
        raise ValueError("register_source: draw must be callable, and an iterative source (refit) needs rounds")
    SOURCES[name] = CandidateSource(name, draw, needs_sampler, rounds, refit, uses_sample_spread)
    return SOURCES[name]


def get_source(name: str) -> CandidateSource:
    try:
        return SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown candidate source {name!r}; registered: {sorted(SOURCES)} "
                         f"(dt_gym.refine.sources.register_source adds one)") from None


# ---------------------------------------------------------------------------------------------- shipped sources
def _perturb(req: SourceRequest) -> torch.Tensor:
    cfg = req.config
    scale = None
    if cfg.sigma_from_samples > 1:
        B, H, A = req.actions.shape
        spread, _ = checked_samples(req.require_sampler().sample(cfg.sigma_from_samples)[0],
                                    (B, cfg.sigma_from_samples, H, A), req.low, req.high, req.sampler, "raise",
                                    req.actions.device)
        scale = spread.std(dim=1) / max(float(spread.std()), 1e-6)  # unit mean spread: sigma keeps its size
    return make_candidates(req.actions, req.n + 1, cfg.sigma, cfg.rho, req.low, req.high, req.generator,
                           cfg.perturb_dims, scale)[:, 1:]


def _policy(req: SourceRequest) -> torch.Tensor:
    return req.require_sampler().sample(req.n)[0]


def _renoise(req: SourceRequest) -> torch.Tensor:
    renoise = getattr(req.require_sampler(), "renoise", None)
    if renoise is None:
        raise ValueError("RefinerConfig(source='renoise') needs a sampler with renoise() (a dt_gym policy)")
    return renoise(req.actions, req.plan, req.n, req.config.renoise_time)[0]


def _cem_refit(req: SourceRequest, cand: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """Refit the search distribution to the elites and draw the next ``N - 1`` candidates (+ the proposal)."""
    cfg = req.config
    B, N, H, A = cand.shape
    top = scores.topk(cfg.cem_elites, dim=1).indices  # (B, k)
    elites = cand[torch.arange(B, device=cand.device)[:, None], top]  # (B, k, H, A)
    mean, std = elites.mean(1), elites.std(1, correction=0).clamp_min(1e-3)
    noise = ar1_noise((B, N - 1, H, A), 1.0, cfg.rho, req.generator).to(cand) * std[:, None]
    if cfg.perturb_dims:
        mask = torch.zeros(A, device=cand.device)
        mask[list(cfg.perturb_dims)] = 1.0
        noise = noise * mask
    new = mean[:, None] + noise
    proposal = req.actions
    lo, hi = proposal[:, None] - cfg.trust_region, proposal[:, None] + cfg.trust_region
    new = torch.minimum(torch.maximum(new, lo), hi)
    new = torch.maximum(torch.minimum(new, req.high), req.low)
    return torch.cat([proposal[:, None], new], dim=1)


register_source("perturb", _perturb, uses_sample_spread=True)
register_source("policy", _policy, needs_sampler=True)
register_source("renoise", _renoise, needs_sampler=True)
register_source("cem", _perturb, rounds=lambda cfg: cfg.cem_iterations, refit=_cem_refit, uses_sample_spread=True)
