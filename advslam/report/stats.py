"""Statistics of seeded runs, and the one rule that sets an attack against its control.

- :func:`mean_ci`: a mean over seeds with its Student-t 95 % interval, clipped to the metric's range (an ATE
  interval never dips below 0, a percentage stays in [0, 100]). Student t, not the bootstrap: at the 5 seeds a
  cell has, a BCa bootstrap interval covered the true mean ~87 % of the time for a nominal 95 %; t covers ~95 %
  for normal and ~94 % for moderately skewed values (``tests/test_stats.py`` simulates it).
- :func:`compare`: **the verdict rule**. An attack that is one run (one seed, or seeds that all repeat the same
  value: a deterministic attack on a deterministic SLAM) is set against the control's 95 % *prediction interval*
  for one new run; an attack over several differing seeds against Welch's 95 % CI of the difference of means.
  Either way it states the minimum detectable effect: the difference the test had 80 % power to see, so a
  "no effect" has a size.
- :func:`bisect_eps`: the break point eps* of a response that should rise with eps, with both ends evaluated
  first and a non-monotone response reported as such.

With one value there is no spread and the interval is ``(nan, nan)``: a single run is never presented as a finding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from advslam.errors import ConfigError

CONFIDENCE = 0.95
#: The power at which :func:`compare` states the minimum detectable effect.
POWER = 0.80
#: Ranges of the metrics the notebooks report: an interval is clipped to them.
PERCENT, NON_NEGATIVE = (0.0, 100.0), (0.0, math.inf)


@dataclass(frozen=True)
class Estimate:
    """A mean with its 95 % interval over ``n`` units (``of``: seeds, or e.g. frames)."""

    mean: float
    low: float
    high: float
    n: int
    of: str = "seeds"

    def as_dict(self, prefix: str = "") -> dict:
        return {f"{prefix}mean": self.mean, f"{prefix}ci_low": self.low, f"{prefix}ci_high": self.high,
                f"{prefix}n": self.n}

    def __str__(self) -> str:
        if self.n < 2:
            return f"{self.mean:.4g} (1 run, no CI)"
        return f"{self.mean:.4g} [{self.low:.4g}, {self.high:.4g}] ({self.n} {self.of})"


def _values(values: Sequence[float], what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"{what}: need a non-empty list of numbers, got {values!r}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what}: non-finite value in {values!r}")
    return a


def _clip(est: Estimate, bounds: tuple[float, float] | None) -> Estimate:
    if bounds is None or math.isnan(est.low):
        return est
    lo, hi = bounds
    return Estimate(est.mean, min(max(est.low, lo), hi), max(min(est.high, hi), lo), est.n, est.of)


def mean_ci(values: Sequence[float], *, confidence: float = CONFIDENCE,
            bounds: tuple[float, float] | None = None, of: str = "seeds") -> Estimate:
    """The mean of ``values`` and its Student-t interval (scipy's one-sample t), clipped to ``bounds`` (e.g.
    :data:`PERCENT`); equal values give a point interval. ``of`` names what the values are over."""
    from scipy.stats import ttest_1samp

    a = _values(values, "mean_ci")
    mean = float(a.mean())
    if a.size < 2:
        return Estimate(mean, math.nan, math.nan, int(a.size), of)
    if np.all(a == a[0]):  # the value itself, not its float sum / n
        return Estimate(float(a[0]), float(a[0]), float(a[0]), int(a.size), of)
    ci = ttest_1samp(a, 0.0).confidence_interval(confidence)
    return _clip(Estimate(mean, float(ci.low), float(ci.high), int(a.size), of), bounds)


def paired_difference(attack: Sequence[float], control: Sequence[float], **kw) -> Estimate:
    """Mean of attack - control over the same units (seeds, frames), with its paired-t interval (pairing
    removes the unit's own effect, e.g. a frame's texture shared by its attacked and its noised copy)."""
    a, c = _values(attack, "paired_difference attack"), _values(control, "paired_difference control")
    if a.shape != c.shape:
        raise ConfigError(f"paired_difference: {a.size} attacked values against {c.size} control values; "
                          "pair each attacked run with the control run of the same seed")
    return mean_ci(a - c, **kw)


def _t(q: float, df: float) -> float:
    from scipy.stats import t

    return float(t.ppf(q, df))


def prediction_interval(values: Sequence[float], *, confidence: float = CONFIDENCE) -> Estimate:
    """The mean of ``values`` and the interval one *new* run falls in with ``confidence``: mean ± t(n-1) · s ·
    sqrt(1 + 1/n), the textbook normal-model prediction interval. A single (deterministic) attacked run is set
    against this, not against the CI of the control's mean, which narrows with every seed and so calls a run
    with no effect "beyond" by its own scatter. Written here because scipy has no prediction interval."""
    a = _values(values, "prediction_interval")
    if a.size < 2:
        return Estimate(float(a.mean()), math.nan, math.nan, int(a.size))
    mean = float(a.mean())
    half = _t(0.5 + confidence / 2, a.size - 1) * float(a.std(ddof=1)) * math.sqrt(1 + 1 / a.size)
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


#: The kinds of verdict :func:`compare` gives.
LARGER, SMALLER, NO_EFFECT, NO_VERDICT = "larger", "smaller", "no effect", "no verdict"


@dataclass(frozen=True)
class Comparison:
    """An attack's runs against its control's, by :func:`compare`."""

    verdict: str  #: LARGER / SMALLER than the control, NO_EFFECT, or NO_VERDICT (see ``reason``)
    #: the control's prediction interval for one run (``single``), else the CI of mean(attack) - mean(control)
    interval: Estimate | None
    #: the smallest |attack - control| the test had :data:`POWER` to detect at these seeds and spreads
    mde: float | None
    single: bool  #: the attack counted as one run (one seed, or seeds that all repeat one value)
    reason: str = ""  #: why there is no verdict


def is_single_run(values: Sequence[float]) -> bool:
    """One run, or seeds that all give the same value (a deterministic attack on a deterministic SLAM repeats
    one run, and repeating it adds no information)."""
    a = _values(values, "is_single_run")
    return a.size < 2 or bool(np.all(a == a[0]))


def compare(attack: Sequence[float], control: Sequence[float], *, confidence: float = CONFIDENCE,
            power: float = POWER) -> Comparison:
    """The verdict rule (module docstring): one attacked run against the control's prediction interval, several
    against Welch's CI of the difference of means; with the minimum detectable effect at ``power``.

    The minimum detectable effect is the usual (t_(1-alpha/2) + t_power) x standard error, with the standard
    error of the test used: s_c sqrt(1 + 1/n_c) for one run, Welch's sqrt(s_a^2/n_a + s_c^2/n_c) (and its
    Welch-Satterthwaite degrees of freedom) for two samples. A control of one seed, or of seeds that all agree,
    has no spread to judge by: no verdict.
    """
    a, c = _values(attack, "compare attack"), _values(control, "compare control")
    single = is_single_run(a)
    if c.size < 2:
        return Comparison(NO_VERDICT, None, None, single, "control of one seed: no spread")
    if np.all(c == c[0]):
        return Comparison(NO_VERDICT, None, None, single, "the control's seeds all give the same value: no spread")
    alpha = 1 - confidence
    if single:
        interval = prediction_interval(c, confidence=confidence)
        x = float(a[0])
        larger, smaller = x > interval.high, x < interval.low
        se, df = float(c.std(ddof=1)) * math.sqrt(1 + 1 / c.size), c.size - 1
    else:
        interval = mean_difference(a, c, confidence=confidence)
        larger, smaller = interval.low > 0, interval.high < 0
        va, vc = a.var(ddof=1) / a.size, c.var(ddof=1) / c.size
        se = math.sqrt(va + vc)
        df = (va + vc) ** 2 / (va ** 2 / (a.size - 1) + vc ** 2 / (c.size - 1))
    mde = (_t(1 - alpha / 2, df) + _t(power, df)) * se
    return Comparison(LARGER if larger else SMALLER if smaller else NO_EFFECT, interval, float(mde), single)


@dataclass(frozen=True)
class BreakPoint:
    """The smallest eps whose response reaches the threshold, with the values the search measured.

    ``eps_star`` is the smallest eps seen to break (None: nothing in [lo, hi] did). ``below_lo``: the lowest
    budget already broke, so eps* <= lo is all that is known. ``monotone`` is False when a budget broke while a
    larger one did not: the response does not rise with eps, eps* is then only the smallest budget seen to
    break, and the search stopped rather than bisect a curve that is not one-crossing.
    """

    eps_star: float | None
    threshold: float
    evaluations: dict[float, float]
    monotone: bool = True
    below_lo: bool = False

    @property
    def margin(self) -> float:
        """How far the largest eps tried stays below the threshold (0 when it broke)."""
        top = self.evaluations[max(self.evaluations)]
        return max(self.threshold - top, 0.0)


def bisect_eps(response: Callable[[float], float], threshold: float, lo: float = 0.0, hi: float = 0.30, *,
               tol: float = 0.005) -> BreakPoint:
    """eps* = the smallest eps in [lo, hi] with ``response(eps) >= threshold`` (e.g. the fraction of LOST
    frames reaching 5 %), to within ``tol``. Both ends are evaluated first: ``hi`` unbroken gives eps* = None
    (and the margin says by how much), ``lo`` broken gives eps* = lo with ``below_lo``, ``lo`` broken while
    ``hi`` is not is reported non-monotone and not bisected. Between them it bisects, keeping every visited
    point below ``lo`` unbroken and above ``hi`` broken, so the ends are where a response that does not rise
    with eps can show; a hump (broken only between the ends) reads as unbroken, as no visited point shows it.
    """
    if not 0 <= lo < hi or not tol > 0:
        raise ConfigError(f"bisect_eps: need 0 <= lo < hi and tol > 0, got lo={lo}, hi={hi}, tol={tol}")
    seen: dict[float, float] = {}

    def broken(eps: float) -> bool:
        eps = round(eps, 12)
        if eps not in seen:
            seen[eps] = float(response(eps))
        return seen[eps] >= threshold

    top, bottom = broken(hi), broken(lo)
    if not top:
        return BreakPoint(lo if bottom else None, threshold, seen, monotone=not bottom)
    if bottom:
        return BreakPoint(lo, threshold, seen, below_lo=True)
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if broken(mid):
            hi = mid
        else:
            lo = mid
    return BreakPoint(hi, threshold, seen)
