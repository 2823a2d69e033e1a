"""Bootstrap CIs cover the truth as often as they claim; the bisection finds a known break point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from advslam.errors import ConfigError
from advslam.report.stats import advantage, bisect_eps, bootstrap_mean, paired_difference


def test_bootstrap_ci_covers_the_true_mean_about_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    true_mean, trials = 0.02, 300
    hits = 0
    for t in range(trials):
        sample = rng.normal(true_mean, 0.005, size=8)
        est = bootstrap_mean(sample, seed=t, resamples=999)
        assert est.low <= est.mean <= est.high
        hits += est.low <= true_mean <= est.high
    # The bootstrap undercovers a little with 8 values; 95 % nominal should land well within [0.85, 0.99].
    assert 0.85 <= hits / trials <= 0.99


def test_one_run_has_no_interval_and_equal_runs_a_point_interval():
    one = bootstrap_mean([0.3])
    assert one.n == 1 and math.isnan(one.low) and "no CI" in str(one)
    same = bootstrap_mean([0.1, 0.1, 0.1])
    assert (same.low, same.high) == (0.1, 0.1)


def test_paired_difference_removes_the_shared_seed_effect():
    rng = np.random.default_rng(1)
    seed_effect = rng.normal(0, 1.0, size=10)  # large, shared by attack and control of one seed
    control = 5 + seed_effect
    attack = control + 0.5 + rng.normal(0, 0.01, size=10)
    d = paired_difference(attack, control)
    assert d.low > 0.45 and d.high < 0.55
    with pytest.raises(ConfigError, match="pair each"):
        paired_difference([1.0, 2.0], [1.0])


@pytest.mark.parametrize("true_eps", [0.013, 0.1, 0.27])
def test_bisection_finds_a_known_threshold(true_eps):
    calls = []

    def lost_fraction(eps):  # monotone: 0 below the break point, rising above it
        calls.append(eps)
        return 0.0 if eps < true_eps else 0.05 + (eps - true_eps)

    bp = bisect_eps(lost_fraction, threshold=0.05, tol=0.002)
    assert true_eps <= bp.eps_star <= true_eps + 0.002
    assert len(calls) == len(set(calls)) <= 10 and bp.margin == 0.0


def test_bisection_reports_the_margin_when_nothing_breaks():
    bp = bisect_eps(lambda eps: eps / 10, threshold=0.05)
    assert bp.eps_star is None and bp.margin == pytest.approx(0.05 - 0.03)
    assert advantage(None, 0.1) is None and advantage(0.2, 0.05) == 4.0
