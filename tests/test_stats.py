"""Wilson intervals and the ablation plot that draws them."""

import doctest

import pytest

from dt_gym.evaluation import stats
from dt_gym.evaluation.stats import format_rate, wilson_interval


def test_wilson_matches_the_closed_form_and_its_doctest():
    assert doctest.testmod(stats).failed == 0
    lo, hi = wilson_interval(35, 100)
    assert lo == pytest.approx(0.26364, abs=1e-5) and hi == pytest.approx(0.44746, abs=1e-5)


@pytest.mark.parametrize("k,n", [(0, 100), (100, 100), (0, 1), (1, 1), (0, 20)])
def test_wilson_bounds_are_exact_at_zero_and_all_successes(k, n):
    lo, hi = wilson_interval(k, n)
    assert (lo == 0.0) == (k == 0) and (hi == 1.0) == (k == n)
    assert lo <= k / n <= hi


def test_wilson_rejects_impossible_counts():
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        wilson_interval(5, 3)
    assert format_rate(0, 0).startswith("nan%")


def test_ablation_plot_accepts_zero_success_rows(tmp_path):
    from dt_gym.experiments.ablation import _plot

    # a zero-success row as older runs stored it: the lower bound a rounding error above the rate
    rows = [{"env_id": "t", "variant": "random", "successes": 0, "episodes": 100, "success_rate": 0.0,
             "wilson95": [3.5e-18, 0.037]},
            {"env_id": "t", "variant": "traj", "successes": 35, "episodes": 100, "success_rate": 0.35,
             "wilson95": list(wilson_interval(35, 100))}]
    _plot(rows, {"t": "task"}, tmp_path / "a.png")
    assert (tmp_path / "a.png").stat().st_size > 5_000


def test_exact_mcnemar_on_known_tables():
    from dt_gym.evaluation.stats import mcnemar_exact, paired_counts

    assert paired_counts([1, 1, 0, 0], [1, 0, 1, 1]) == (1, 2)
    assert mcnemar_exact([1, 1, 0, 0], [1, 0, 1, 1]) == 1.0  # 1 vs 2 discordant: p = 2 * P(X <= 1 | 3) = 1
    assert abs(mcnemar_exact([1] * 8 + [0] * 4, [0] * 8 + [1] * 0 + [0] * 4) - 2 / 2**8) < 1e-12
    assert mcnemar_exact([0, 1], [0, 1]) == 1.0
    with pytest.raises(ValueError, match="pair them"):
        mcnemar_exact([1], [1, 0])


def test_binomial_greater_is_the_exact_upper_tail():
    from dt_gym.evaluation.stats import binomial_greater

    assert binomial_greater(10, 10, 0.5) == 0.5**10 and binomial_greater(0, 10, 0.3) == pytest.approx(1.0)
    assert abs(binomial_greater(15, 20, 0.5) - 0.0206947) < 1e-6  # scipy.stats.binomtest(15, 20, alternative=greater)
    # the tail grows as the bar drops, and P(X >= k) + P(X <= k - 1) = 1
    assert binomial_greater(60, 100, 0.5) < binomial_greater(55, 100, 0.5) < 0.5
    lower = sum(__import__("math").comb(100, i) * 0.5**100 for i in range(60))
    assert abs(binomial_greater(60, 100, 0.5) + lower - 1) < 1e-12
    with pytest.raises(ValueError, match="p0"):
        binomial_greater(3, 2, 0.5)
