"""The statistics every verdict rests on: intervals that cover at the seed count used, the one comparison rule
with its minimum detectable effect, and a break-point search that evaluates both ends and reports a response
that does not rise with eps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from advslam.errors import ConfigError
from advslam.report import stats
from advslam.report.stats import bisect_eps, compare, mean_ci, paired_difference


@pytest.mark.parametrize("draw, truth", [
    (lambda rng: rng.normal(0.02, 0.005, 5), 0.02),  # e.g. ATE over five seeds
    (lambda rng: rng.gamma(4.0, 1.0, 5), 4.0),  # a right-skewed metric
])
def test_the_interval_covers_the_true_mean_at_five_seeds(draw, truth):
    rng = np.random.default_rng(0)
    trials = 2000
    hits = 0
    for _ in range(trials):
        est = mean_ci(draw(rng))
        assert est.low <= est.mean <= est.high
        hits += est.low <= truth <= est.high
    assert hits / trials >= 0.93  # nominal 95 %, at the n = 5 the notebooks use


def test_an_interval_respects_its_metrics_range():
    ate = mean_ci([0.001, 0.0, 0.02, 0.0, 0.0], bounds=stats.NON_NEGATIVE)
    assert ate.low == 0.0 and ate.high > ate.mean
    lost = mean_ci([100.0, 100.0, 60.0, 100.0, 100.0], bounds=stats.PERCENT)
    assert lost.high == 100.0 and lost.low < lost.mean


def test_one_run_has_no_interval_and_equal_runs_a_point_interval():
    one = mean_ci([0.3])
    assert one.n == 1 and math.isnan(one.low) and "no CI" in str(one)
    same = mean_ci([0.1, 0.1, 0.1])
    assert (same.low, same.high) == (0.1, 0.1)
    assert "9 frames" in str(mean_ci(np.arange(9.0), of="frames"))


def test_paired_difference_removes_the_shared_unit_effect():
    rng = np.random.default_rng(1)
    unit_effect = rng.normal(0, 1.0, size=10)  # large, shared by attack and control of one frame
    control = 5 + unit_effect
    attack = control + 0.5 + rng.normal(0, 0.01, size=10)
    d = paired_difference(attack, control)
    assert d.low > 0.45 and d.high < 0.55
    with pytest.raises(ConfigError, match="pair each"):
        paired_difference([1.0, 2.0], [1.0])


def test_a_deterministic_attack_is_one_run_against_the_prediction_interval():
    control = [0.010, 0.012, 0.011, 0.013, 0.009]
    # Five seeds that all repeat one value are one run: 0.0135 lies inside the control's prediction interval
    # for one run, though outside the CI of its mean (the over-call the rule exists to prevent).
    c = compare([0.0135] * 5, control)
    assert c.single and c.verdict == stats.NO_EFFECT
    assert c.interval.low < 0.0135 < c.interval.high
    assert not (mean_ci(control).low <= 0.0135 <= mean_ci(control).high)
    assert compare([0.03] * 5, control).verdict == stats.LARGER
    assert compare([0.0], control).verdict == stats.SMALLER


def test_several_seeds_are_judged_by_welchs_interval():
    control = [10.0, 12.0, 11.0, 13.0, 9.0]
    c = compare([20.0, 22.0, 19.0, 21.0, 23.0], control)
    assert not c.single and c.verdict == stats.LARGER and c.interval.low > 0
    none = compare([11.0, 12.0, 10.0, 13.0, 10.5], control)
    assert none.verdict == stats.NO_EFFECT and none.interval.low < 0 < none.interval.high


@pytest.mark.parametrize("single", [True, False])
def test_the_minimum_detectable_effect_is_detected_80_percent_of_the_time(single):
    rng = np.random.default_rng(2)
    trials, hits = 1000, 0
    probe = compare([0.0] if single else list(rng.normal(0, 1, 5)), list(rng.normal(0, 1, 5)))
    assert probe.mde > 0
    for _ in range(trials):
        control = rng.normal(0, 1, 5)
        ref = compare([0.0] if single else list(rng.normal(0, 1, 5)), list(control))
        effect = ref.mde  # shift by this trial's own stated MDE
        attack = [effect + rng.normal(0, 1)] if single else list(effect + rng.normal(0, 1, 5))
        hits += compare(attack, list(control)).verdict == stats.LARGER
    # the normal-approximation MDE with t quantiles: power about 0.8 (a little above, as the spread is
    # estimated from the same sample it is tested on)
    assert 0.70 <= hits / trials <= 0.95


def test_no_verdict_without_a_control_spread():
    assert compare([1.0], [2.0]).verdict == stats.NO_VERDICT
    c = compare([1.0, 2.0], [0.0, 0.0, 0.0])
    assert c.verdict == stats.NO_VERDICT and "no spread" in c.reason and c.mde is None


@pytest.mark.parametrize("true_eps", [0.013, 0.1, 0.27])
def test_bisection_finds_a_known_threshold(true_eps):
    calls = []

    def lost_fraction(eps):  # monotone: 0 below the break point, rising above it
        calls.append(eps)
        return 0.0 if eps < true_eps else 0.05 + (eps - true_eps)

    bp = bisect_eps(lost_fraction, threshold=0.05, lo=0.001, tol=0.002)
    assert true_eps <= bp.eps_star <= true_eps + 0.002
    assert calls[:2] == [0.3, 0.001]  # both ends first
    assert len(calls) == len(set(calls)) <= 11 and bp.margin == 0.0 and bp.monotone and not bp.below_lo


def test_bisection_reports_the_margin_when_nothing_breaks():
    bp = bisect_eps(lambda eps: eps / 10, threshold=0.05)
    assert bp.eps_star is None and bp.margin == pytest.approx(0.05 - 0.03) and bp.monotone


def test_a_break_at_the_lowest_budget_is_an_upper_bound():
    bp = bisect_eps(lambda eps: 0.5, threshold=0.05, lo=0.004)
    assert bp.eps_star == 0.004 and bp.below_lo and set(bp.evaluations) == {0.004, 0.3}


def test_a_response_that_falls_with_eps_is_reported_not_bisected():
    bp = bisect_eps(lambda eps: 0.2 if eps < 0.1 else 0.0, threshold=0.05, lo=0.004)
    assert not bp.monotone and bp.eps_star == 0.004 and len(bp.evaluations) == 2
