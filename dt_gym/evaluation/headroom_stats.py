"""Selectable headroom, corrected for luck: how much choosing among candidate chunks at one state can gain.

Input: per decision point an ``(N, R)`` boolean outcome matrix, candidate ``k`` continued ``R`` times with
independent continuation noise (:mod:`dt_gym.experiments.candidate_labels`). "Some candidate succeeded" is not
headroom by itself: ``N`` interchangeable coins give it by chance. What separates a better chunk from a luckier
continuation is the spread of the candidates' success *probabilities* against the spread of outcomes of one
candidate:

* ``within`` - the continuation (luck) variance, the mean over candidates of the unbiased Bernoulli variance
  ``p_k (1 - p_k) R / (R - 1)``;
* ``between`` - the variance of the candidates' true success probabilities, by the method of moments
  ``var_k(p_hat_k) - within / R`` (an unbiased estimate; it can come out below 0 when there is no chunk effect);
* a permutation test of "no chunk effect" per decision step: the statistic ``sum over decisions of
  var_k(p_hat_k)`` against the same with the ``N * R`` outcomes of each decision shuffled among its candidates;
* the **split-sample ceiling**: pick the candidate with the best mean over ``R - 1`` continuations and score it
  on the held-out one (every continuation held out in turn): what a selector that knew the outcome statistics
  could get, without the winner's curse of scoring a pick on the data it was picked on;
* the proposal's, a random candidate's and each scorer's pick's estimated success (their picks never saw the
  outcomes, so the mean over all ``R`` is unbiased).
"""

from __future__ import annotations

import numpy as np

__all__ = ["decision_stats", "summarize_decisions", "permutation_p", "headroom_markdown"]


def decision_stats(outcomes: np.ndarray, picks: dict[str, int] | None = None, rng=None) -> dict:
    """The statistics of one decision's ``(N, R)`` outcomes (candidate 0 is the proposal)."""
    o = np.asarray(outcomes, dtype=float)
    if o.ndim != 2 or o.shape[0] < 2:
        raise ValueError(f"decision_stats: outcomes must be (N >= 2, R), got {o.shape}")
    N, R = o.shape
    p = o.mean(1)
    out = {"proposal": float(p[0]), "random": float(p[1:].mean()), "mean": float(p.mean()),
           "any_first": float(o[:, 0].any()), "best_p_hat": float(p.max())}
    if R >= 2:
        within = float(np.mean(p * (1 - p) * R / (R - 1)))
        out.update(within=within, between=float(p.var(ddof=1) - within / R))
        rng = rng if rng is not None else np.random.default_rng(0)
        ceil = []
        for r in range(R):  # hold out continuation r, pick by the others (ties: the mean of the tied)
            rest = np.delete(o, r, axis=1).mean(1)
            best = np.flatnonzero(rest == rest.max())
            ceil.append(float(o[best, r].mean()))
        out["split_ceiling"] = float(np.mean(ceil))
    for name, k in (picks or {}).items():
        out[f"pick_{name}"] = float(p[int(k)])
    return out


def permutation_p(matrices: list[np.ndarray], permutations: int = 2000, seed: int = 0) -> float | None:
    """One-sided p-value of "the candidates of a decision are interchangeable" over several decisions, by
    shuffling each decision's outcomes among its candidates (``None`` with fewer than 2 continuations)."""
    mats = [np.asarray(m, dtype=float) for m in matrices if np.asarray(m).shape[1] >= 2]
    if not mats:
        return None
    stat = sum(m.mean(1).var() for m in mats)
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(permutations):
        s = 0.0
        for m in mats:
            flat = rng.permutation(m.ravel()).reshape(m.shape)
            s += flat.mean(1).var()
        hits += s >= stat - 1e-12
    return (hits + 1) / (permutations + 1)


def summarize_decisions(decisions: list[dict], permutations: int = 2000) -> list[dict]:
    """Rows per decision step ``t`` (and ``"all"``): the mean of :func:`decision_stats` over the decisions there,
    their count and the permutation p-value. ``decisions``: ``{"t", "outcomes" (N, R), "picks"}`` each."""
    rows = []
    for t in [*sorted({d["t"] for d in decisions}), "all"]:
        ds = [d for d in decisions if t == "all" or d["t"] == t]
        stats = [decision_stats(d["outcomes"], d.get("picks")) for d in ds]
        keys = [k for k in stats[0] if all(k in s for s in stats)]
        row = {"t": t, "n": len(ds), **{k: float(np.mean([s[k] for s in stats])) for k in keys}}
        row["p_chunk_effect"] = permutation_p([d["outcomes"] for d in ds], permutations)
        rows.append(row)
    return rows


def headroom_markdown(rows: list[dict]) -> str:
    """The headroom table: success probabilities in %, variances as is."""
    picks = sorted({k for r in rows for k in r if k.startswith("pick_")})
    head = ["t", "decisions", "proposal", "random", "split-sample ceiling", *[p.removeprefix("pick_") for p in picks],
            "between var", "within var", "p (no chunk effect)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def pct(r, k):
        return f"{100 * r[k]:.1f}%" if k in r else "-"

    for r in rows:
        p = r.get("p_chunk_effect")
        cells = [str(r["t"]), str(r["n"]), pct(r, "proposal"), pct(r, "random"), pct(r, "split_ceiling"),
                 *[pct(r, k) for k in picks], f"{r.get('between', float('nan')):.3f}",
                 f"{r.get('within', float('nan')):.3f}", "-" if p is None else f"{p:.3g}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
