"""Statistics of seeded runs: bootstrap confidence intervals, paired attack-vs-control differences, and the
bisection that finds the break point eps* of a monotone response.

Bootstrap intervals come from :func:`scipy.stats.bootstrap` (BCa where it is defined, percentile otherwise),
seeded, so a table's CI is reproducible. With one value there is no spread to resample and the interval is
``(nan, nan)``: a single run is never presented as a finding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from advslam.errors import ConfigError

CONFIDENCE = 0.95
RESAMPLES = 9999


@dataclass(frozen=True)
class Estimate:
    """A mean with its bootstrap CI over ``n`` seeds."""

    mean: float
    low: float
    high: float
    n: int

    def as_dict(self, prefix: str = "") -> dict:
        return {f"{prefix}mean": self.mean, f"{prefix}ci_low": self.low, f"{prefix}ci_high": self.high,
                f"{prefix}n": self.n}

    def __str__(self) -> str:
        if self.n < 2:
            return f"{self.mean:.4g} (1 run, no CI)"
        return f"{self.mean:.4g} [{self.low:.4g}, {self.high:.4g}] ({self.n} seeds)"


def _values(values: Sequence[float], what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"{what}: need a non-empty list of numbers, got {values!r}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what}: non-finite value in {values!r}")
    return a


def bootstrap_mean(values: Sequence[float], *, confidence: float = CONFIDENCE, seed: int = 0,
                   resamples: int = RESAMPLES) -> Estimate:
    """The mean of ``values`` and its bootstrap CI."""
    a = _values(values, "bootstrap_mean")
    if a.size < 2 or np.all(a == a[0]):
        low = high = float(a[0]) if a.size >= 2 else math.nan
        return Estimate(float(a.mean()), low, high, int(a.size))
    from scipy.stats import bootstrap

    res = bootstrap((a,), np.mean, confidence_level=confidence, n_resamples=resamples, method="BCa",
                    random_state=np.random.default_rng(seed))
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(low) and math.isfinite(high)):  # BCa undefined (e.g. ties): fall back to percentile
        res = bootstrap((a,), np.mean, confidence_level=confidence, n_resamples=resamples, method="percentile",
                        random_state=np.random.default_rng(seed))
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return Estimate(float(a.mean()), low, high, int(a.size))


def paired_difference(attack: Sequence[float], control: Sequence[float], **kw) -> Estimate:
    """Mean of attack - control over the same seeds, with its bootstrap CI (pairing removes the seed's own
    effect, e.g. the RANSAC seed shared by an attacked run and its control)."""
    a, c = _values(attack, "paired_difference attack"), _values(control, "paired_difference control")
    if a.shape != c.shape:
        raise ConfigError(f"paired_difference: {a.size} attacked values against {c.size} control values; "
                          "pair each attacked run with the control run of the same seed")
    return bootstrap_mean(a - c, **kw)


def prediction_interval(values: Sequence[float], *, confidence: float = CONFIDENCE) -> Estimate:
    """The mean of ``values`` and the interval one *new* run falls in with ``confidence``: mean ± t(n-1) · s ·
    sqrt(1 + 1/n), the textbook normal-model prediction interval. A single (deterministic) attacked run is set
    against this, not against the CI of the control's mean, which narrows with every seed and so calls a run
    with no effect "beyond" by its own scatter. Written here because scipy has no prediction interval."""
    from scipy.stats import t

    a = _values(values, "prediction_interval")
    if a.size < 2:
        return Estimate(float(a.mean()), math.nan, math.nan, int(a.size))
    mean = float(a.mean())
    half = float(t.ppf(0.5 + confidence / 2, a.size - 1) * a.std(ddof=1) * math.sqrt(1 + 1 / a.size))
    return Estimate(mean, mean - half, mean + half, int(a.size))


def mean_difference(attack: Sequence[float], control: Sequence[float], *,
                    confidence: float = CONFIDENCE) -> Estimate:
    """mean(attack) - mean(control) of two independent samples (different seeds, not paired), with Welch's t
    interval (scipy). Not a bootstrap: with 3-5 values a side a two-sample bootstrap CI is too narrow (it
    called 11-19 % of no-effect pairs "beyond" in simulation, against Welch's 4 %)."""
    from scipy.stats import ttest_ind

    a, c = _values(attack, "mean_difference attack"), _values(control, "mean_difference control")
    diff, n = float(a.mean() - c.mean()), int(min(a.size, c.size))
    if a.size < 2 or c.size < 2:
        return Estimate(diff, math.nan, math.nan, n)
    if a.var() == 0 and c.var() == 0:
        return Estimate(diff, diff, diff, n)
    ci = ttest_ind(a, c, equal_var=False).confidence_interval(confidence)
    return Estimate(diff, float(ci.low), float(ci.high), n)


@dataclass(frozen=True)
class BreakPoint:
    """The smallest eps whose response reaches the threshold (``None``: none in [lo, hi]), with the values
    the bisection measured."""

    eps_star: float | None
    threshold: float
    evaluations: dict[float, float]

    @property
    def margin(self) -> float:
        """How far the largest eps tried stays below the threshold (0 when it broke)."""
        top = self.evaluations[max(self.evaluations)]
        return max(self.threshold - top, 0.0)


def bisect_eps(response: Callable[[float], float], threshold: float, lo: float = 0.0, hi: float = 0.30, *,
               tol: float = 0.005) -> BreakPoint:
    """Bisection for eps* = the smallest eps in (lo, hi] with ``response(eps) >= threshold`` (e.g. the
    fraction of LOST frames reaching 5 %), for a response that grows with eps. ``hi`` is evaluated first: if
    it does not break, eps* is None and the margin says by how much. The result is within ``tol`` of eps*.
    """
    if not 0 <= lo < hi or not tol > 0:
        raise ConfigError(f"bisect_eps: need 0 <= lo < hi and tol > 0, got lo={lo}, hi={hi}, tol={tol}")
    seen: dict[float, float] = {}

    def f(eps: float) -> float:
        eps = round(eps, 12)
        if eps not in seen:
            seen[eps] = float(response(eps))
        return seen[eps]

    if f(hi) < threshold:
        return BreakPoint(None, threshold, seen)
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if f(mid) >= threshold:
            hi = mid
        else:
            lo = mid
    return BreakPoint(hi, threshold, seen)


def advantage(eps_noise: float | None, eps_attack: float | None) -> float | None:
    """eps*_noise / eps*_attack: how many times less budget the attack needs than noise to break tracking
    (None when either never broke it)."""
    if eps_noise is None or eps_attack is None:
        return None
    return eps_noise / eps_attack
