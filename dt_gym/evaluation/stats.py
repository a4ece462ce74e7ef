"""Success-rate statistics: Wilson score intervals (well behaved at 0% and 100%, unlike the normal
approximation), a one-line formatter used by every table, and the exact McNemar test for paired comparisons
(two variants on the same seeds)."""

from __future__ import annotations

import math

__all__ = ["wilson_interval", "format_rate", "mcnemar_exact", "binomial_greater", "paired_counts", "paired_by_seed",
           "cell_summary"]


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (default 95%). Returns ``(low, high)`` in [0, 1].

    Example:
        >>> lo, hi = wilson_interval(95, 100)
        >>> round(lo, 3), round(hi, 3)
        (0.888, 0.978)
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # the bounds are exactly 0 / 1 at 0 / n successes; rounding must not leave them a hair inside the interval
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def format_rate(successes: int, n: int) -> str:
    """``'95.0% [88.8, 97.8] (95/100)'``: rate, Wilson 95% interval in percent, counts."""
    lo, hi = wilson_interval(successes, n)
    rate = 100.0 * successes / n if n else float("nan")
    return f"{rate:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] ({successes}/{n})"


def paired_by_seed(a: dict, b: dict) -> tuple[list[bool], list[bool]]:
    """The per-episode successes of two results (``{"per_episode": [{"seed", "success"}, ...]}``) on the seeds
    both ran, in seed order: the pairs :func:`paired_counts` and :func:`mcnemar_exact` take."""
    sa = {e["seed"]: e["success"] for e in a.get("per_episode", [])}
    sb = {e["seed"]: e["success"] for e in b.get("per_episode", [])}
    seeds = sorted(sa.keys() & sb.keys())
    return [sa[s] for s in seeds], [sb[s] for s in seeds]


def paired_counts(a, b) -> tuple[int, int]:
    """Discordant pairs of two per-episode success lists on the same seeds: ``(a only, b only)``."""
    a, b = [bool(x) for x in a], [bool(x) for x in b]
    if len(a) != len(b):
        raise ValueError(f"paired_counts: {len(a)} vs {len(b)} episodes; pair them by seed first")
    return sum(x and not y for x, y in zip(a, b)), sum(y and not x for x, y in zip(a, b))


def mcnemar_exact(a, b) -> float:
    """Two-sided exact McNemar p-value for paired successes ``a``, ``b`` (same seeds): the binomial test of the
    discordant pairs against 1/2.

    Example:
        >>> round(mcnemar_exact([1] * 10 + [0] * 10, [0] * 10 + [0] * 10), 4)
        0.002
    """
    only_a, only_b = paired_counts(a, b)
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def binomial_greater(successes: int, n: int, p0: float) -> float:
    """One-sided exact binomial p-value of ``successes`` of ``n`` against a success rate ``p0``:
    ``P(X >= successes)`` for ``X ~ Binomial(n, p0)`` (is the rate above ``p0``, e.g. a goal of 50%?).

    Example:
        >>> round(binomial_greater(15, 20, 0.5), 4)
        0.0207
    """
    if not 0 <= successes <= n or not 0.0 < p0 < 1.0:
        raise ValueError(f"binomial_greater: want 0 <= successes <= n and 0 < p0 < 1, got {successes}, {n}, {p0}")
    return float(min(1.0, sum(math.comb(n, i) * p0**i * (1 - p0) ** (n - i) for i in range(successes, n + 1))))


def cell_summary(cell: dict, base: dict | None = None) -> dict:
    """One arm's cell ``{"per_episode": [{seed, success, failure}, ...]}`` as ``{successes, n, wilson95,
    failures}``, plus ``{wins, losses, mcnemar_p}`` against ``base`` paired by seed (when given and not the same
    cell)."""
    from dt_gym.evaluation.failures import count_failures

    eps = cell["per_episode"]
    k, n = sum(bool(e["success"]) for e in eps), len(eps)
    out = {"successes": k, "n": n, "wilson95": list(wilson_interval(k, n)), "failures": count_failures(eps)}
    if base is not None and base is not cell:
        a, b = paired_by_seed(cell, base)
        wins, losses = paired_counts(a, b)
        out.update(wins=wins, losses=losses, mcnemar_p=mcnemar_exact(a, b))
    return out
