"""Break-point analysis (issue 11, item 4): where does tracking break, and does an attack get there first?

For one (profile, front end, attack) cell and one seed, :func:`find_break_point` bisects over eps for eps*, the
smallest eps at which at least :data:`LOST_FRACTION` of the frames are LOST, recording along the way the inlier
margin curve (median and 5th-percentile PnP inliers, LOST fraction, per eps tried). :func:`summarize_cell` turns
the per-seed results of an attack and of its noise control (paired by seed) into eps*, eps*_noise, the
advantage eps*_noise / eps*_attack with its 95 % CI over seeds, the margin left where nothing up to
:data:`EPS_MAX` breaks tracking, and the pooled curve. "Broken" is a verdict over :data:`MIN_FRAMES` frames or
more: on fewer, one LOST frame is already more than 5 %, and the sentences say so.

The bisection runs in log eps (:func:`advslam.report.stats.bisect_eps` on u = log(eps)): the advantage is a ratio, so
eps* is wanted to a *relative* tolerance, and an eps* of 0.01 and one of 0.2 should be known equally well.
Bisection points sit on a fixed dyadic grid in u, so two profiles (or front ends) searching the same attack
share every eps they both visit, and the perturbation bank serves the second one without new gradients.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from advslam.errors import ConfigError, EvalError
from advslam.slam.state import MAP_INITIALISED
from advslam.report.stats import NON_NEGATIVE, BreakPoint, bisect_eps, mean_ci

#: Tracking counts as broken when at least this fraction of the frames is LOST.
LOST_FRACTION = 0.05
#: The largest budget of the study's grid: an attack that does not break tracking here gets eps* = None.
EPS_MAX = 0.30
#: One grey level: a smaller eps rounds away on 8-bit frames, so the search starts here.
EPS_MIN = 1 / 255
#: Fewest frames over which "broken" (>= LOST_FRACTION LOST) means more than one or two unlucky frames.
MIN_FRAMES = 100
#: eps* to within this relative tolerance by default (issue 30: within 10 %).
REL_TOL = 0.10


@dataclass(frozen=True)
class FrameStats:
    """What one run's frames.csv says about the tracker's margin."""

    frames: int
    median_inliers: float
    p5_inliers: float
    lost_fraction: float

    def as_dict(self) -> dict:
        return {"frames": self.frames, "median_inliers": self.median_inliers, "p5_inliers": self.p5_inliers,
                "lost_pct": round(100 * self.lost_fraction, 2)}


def frame_stats(frames_csv: str | Path) -> FrameStats:
    """Median / 5th-percentile PnP inliers and the LOST fraction of a SLAM run's ``frames.csv``."""
    path = Path(frames_csv)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise EvalError(f"{path}: no frames; was the run empty?")
    if "n_inliers" not in rows[0] or "state" not in rows[0]:
        raise EvalError(f"{path}: needs the columns n_inliers and state; is this a frames.csv of advslam slam?")
    # The frames that initialise a map estimate no pose, so their 0 inliers are no margin: left out of the
    # inlier statistics (LOST frames stay in: their low counts are the margin being used up).
    posed = [r for r in rows if r.get("reason") != MAP_INITIALISED] or rows
    inliers = np.array([float(r["n_inliers"]) for r in posed])
    lost = np.array([r["state"] == "LOST" for r in rows])
    return FrameStats(len(rows), float(np.median(inliers)), float(np.percentile(inliers, 5)), float(lost.mean()))


@dataclass
class SeedBreakPoint:
    """One seed's search: eps* (None: no eps <= eps_max broke tracking) and every eps it ran; ``monotone``
    False when a budget broke tracking while a larger one did not, ``below_min`` when eps_min already broke
    it (eps* <= eps_min)."""

    seed: int
    eps_star: float | None
    curve: dict[float, FrameStats] = field(default_factory=dict)
    monotone: bool = True
    below_min: bool = False

    @property
    def top(self) -> FrameStats:
        """The run at the largest eps tried (eps_max: the bisection tries it first)."""
        return self.curve[max(self.curve)]


def _grid_eps(u: float, eps_min: float, eps_max: float) -> float:
    # Rounded so that the same grid point is the same float (and the same bank key) in every search.
    return float(f"{eps_min * (eps_max / eps_min) ** u:.6g}")


def find_break_point(run_at: Callable[[float], FrameStats], *, seed: int = 0, threshold: float = LOST_FRACTION,
                     eps_min: float = EPS_MIN, eps_max: float = EPS_MAX, rel_tol: float = REL_TOL) -> SeedBreakPoint:
    """Bisect in log eps for the smallest eps in [eps_min, eps_max] whose run has >= ``threshold`` LOST frames.

    ``run_at(eps)`` runs the attack at that budget and returns its :class:`FrameStats`. The result is within a
    factor ``1 + rel_tol`` of eps* (above it: the reported eps* did break tracking). Both ends are tried first
    (:func:`advslam.report.stats.bisect_eps`): eps_max unbroken gives eps* = None, eps_min broken eps* = eps_min.
    """
    if not 0 < eps_min < eps_max:
        raise ConfigError(f"find_break_point: need 0 < eps_min < eps_max, got {eps_min}, {eps_max}")
    if not rel_tol > 0:
        raise ConfigError(f"find_break_point: rel_tol={rel_tol!r} must be > 0 (e.g. 0.25: eps* within 25 %)")
    curve: dict[float, FrameStats] = {}

    def lost_at(u: float) -> float:
        eps = _grid_eps(u, eps_min, eps_max)
        if eps not in curve:
            curve[eps] = run_at(eps)
        return curve[eps].lost_fraction

    tol_u = math.log1p(rel_tol) / math.log(eps_max / eps_min)
    bp: BreakPoint = bisect_eps(lost_at, threshold, 0.0, 1.0, tol=tol_u)
    eps_star = None if bp.eps_star is None else _grid_eps(bp.eps_star, eps_min, eps_max)
    return SeedBreakPoint(seed, eps_star, curve, monotone=bp.monotone, below_min=bp.below_lo)


def max_evaluations(rel_tol: float, eps_min: float = EPS_MIN, eps_max: float = EPS_MAX) -> int:
    """The most runs :func:`find_break_point` makes: both ends, then one per bisection step until the log-eps
    interval is within ``rel_tol`` (two runs only when the largest budget does not break tracking)."""
    tol_u = math.log1p(rel_tol) / math.log(eps_max / eps_min)
    return 2 + max(0, math.ceil(math.log2(1 / tol_u)))


def _pooled_curve(points: Sequence[SeedBreakPoint], clean: Sequence[FrameStats]) -> list[dict]:
    """Mean over the seeds that ran each eps (eps 0: the clean runs)."""
    by_eps: dict[float, list[FrameStats]] = {}
    if clean:
        by_eps[0.0] = list(clean)
    for p in points:
        for eps, s in p.curve.items():
            by_eps.setdefault(eps, []).append(s)
    out = []
    for eps in sorted(by_eps):
        ss = by_eps[eps]
        out.append({"eps": eps, "seeds": len(ss),
                    "median_inliers": round(float(np.mean([s.median_inliers for s in ss])), 2),
                    "p5_inliers": round(float(np.mean([s.p5_inliers for s in ss])), 2),
                    "lost_pct": round(100 * float(np.mean([s.lost_fraction for s in ss])), 2)})
    return out


def _eps_summary(points: Sequence[SeedBreakPoint]) -> float | None:
    """The mean eps* over seeds, or None unless every seed broke tracking (a censored seed has no eps*)."""
    if not points or any(p.eps_star is None for p in points):
        return None
    return round(float(np.mean([p.eps_star for p in points])), 6)


def _margin(points: Sequence[SeedBreakPoint], threshold: float, min_inliers: int | None) -> dict | None:
    """What is left at eps_max when some seed did not break: LOST % short of the threshold, inliers above the
    LOST gate."""
    unbroken = [p for p in points if p.eps_star is None]
    if not unbroken:
        return None
    tops = [p.top for p in unbroken]
    out = {"eps": max(unbroken[0].curve), "seeds_unbroken": len(unbroken),
           "lost_pct_short": round(100 * float(np.mean([max(threshold - t.lost_fraction, 0.0) for t in tops])), 2),
           "median_inliers": round(float(np.mean([t.median_inliers for t in tops])), 2),
           "p5_inliers": round(float(np.mean([t.p5_inliers for t in tops])), 2)}
    if min_inliers is not None:
        out["lost_gate"] = min_inliers
        out["p5_inliers_above_gate"] = round(out["p5_inliers"] - min_inliers, 2)
    return out


def summarize_cell(attack: Sequence[SeedBreakPoint], noise: Sequence[SeedBreakPoint] | None = None, *,
                   clean: Sequence[FrameStats] = (), threshold: float = LOST_FRACTION,
                   min_inliers: int | None = None) -> dict:
    """One cell of the break-point table: eps*, eps*_noise, advantage with its 95 % CI, margin, curve.

    The advantage is paired by seed (seed s of the attack against seed s of the noise control) and its CI is the
    t interval over the per-seed ratios. Where the attack broke tracking on every seed:

    - noise broke it on every seed too: ``advantage`` and ``ci95``;
    - noise broke it on none (up to eps_max): ``advantage_at_least`` = eps_max / eps*_attack, a bound, no CI;
    - noise broke it on some seeds only: the unbroken seeds' ratios are counted at eps_max / eps*_attack (each a
      lower bound), so ``advantage`` is a lower bound of the mean advantage, without a CI (censored values have
      none), and ``noise_seeds_broken`` says how many broke.
    """
    noise = sorted(noise or [], key=lambda p: p.seed)
    if noise and sorted(p.seed for p in noise) != sorted(p.seed for p in attack):
        raise ConfigError(f"summarize_cell: attack seeds {[p.seed for p in attack]} and noise seeds "
                          f"{[p.seed for p in noise]} differ; pair each attacked search with the control's")
    eps_star, eps_noise = _eps_summary(attack), _eps_summary(noise)
    frames = next((s.frames for p in attack for s in p.curve.values()), None)
    out: dict = {"eps_star": eps_star, "eps_star_noise": eps_noise, "advantage": None, "ci95": None,
                 "advantage_lower_bound": False, "frames": frames,
                 "seeds": [p.seed for p in attack],
                 "eps_star_per_seed": [p.eps_star for p in attack],
                 "eps_star_noise_per_seed": [p.eps_star for p in noise] or None,
                 "noise_seeds_broken": sum(p.eps_star is not None for p in noise) if noise else None,
                 "nonmonotone_seeds": [p.seed for p in attack if not p.monotone],
                 "below_min_seeds": [p.seed for p in attack if p.below_min]}
    if eps_star is not None and noise:
        top = max(max(p.curve) for p in noise)
        by_seed = {p.seed: p.eps_star for p in noise}
        if out["noise_seeds_broken"] == 0:
            out["advantage_at_least"] = round(top / eps_star, 4)
        else:
            ratios = [(by_seed[p.seed] or top) / p.eps_star for p in attack]
            est = mean_ci(ratios, bounds=NON_NEGATIVE)
            out["advantage"] = round(est.mean, 4)
            out["advantage_lower_bound"] = out["noise_seeds_broken"] < len(noise)
            # A mean of per-seed lower bounds is a lower bound of the mean; a t interval of censored values is
            # no confidence interval of anything, so none is given then.
            if not out["advantage_lower_bound"] and not math.isnan(est.low):
                out["ci95"] = [round(est.low, 4), round(est.high, 4)]
    out["margin"] = _margin(attack, threshold, min_inliers)
    if noise:
        out["margin_noise"] = _margin(noise, threshold, min_inliers)
    out["curve"] = _pooled_curve(attack, clean)
    if noise:
        out["curve_noise"] = _pooled_curve(noise, clean)
    return out


#: The attacks a break-point table can search: the front end's own network, the transfer attack, the control.
ATTACKS = ("whitebox", "transfer", "noise")
#: Front ends with a network of their own, so a white box exists.
LEARNED = ("xfeat", "aliked", "disk")
#: The default transfer attack as METHOD:SURROGATE (the study's black box: FGSM on a pretrained classifier).
TRANSFER = "fgsm:tflite:mobilenet_v2_1.0_224_quant"


def attack_factories(front_end: str, steps: int, transfer: str = TRANSFER) -> dict[str, Callable]:
    """attack name -> (eps, seed) -> AttackConfig: the white box (PGD with random start on the front end's own
    network and the matching loss; learned front ends only), the transfer attack and the luma-matched noise."""
    from advslam.attacks.config import AttackConfig

    method, _, surrogate = transfer.partition(":")
    if not surrogate:
        raise ConfigError(f"transfer={transfer!r}: give METHOD:SURROGATE, e.g. {TRANSFER}")
    out: dict[str, Callable] = {
        "transfer": lambda eps, seed: AttackConfig(method=method, surrogate=surrogate, resolution="resize", eps=eps,
                                                   seed=seed),
        "noise": lambda eps, seed: AttackConfig(method="noise", channels="shared", eps=eps, seed=seed),
    }
    if front_end in LEARNED:
        out["whitebox"] = lambda eps, seed: AttackConfig(method="pgd", surrogate=f"feature:{front_end}:match",
                                                         eps=eps, steps=steps, random_start=True, seed=seed)
    return out


def break_point_table(seq_dir: str | Path, runs_dir: str | Path, *, frames: int = 30, start: int = 0,
                      seeds: Sequence[int] = (0, 1), profiles: Sequence[str] = ("orbslam2", "vo"),
                      features: Sequence[str] = ("xfeat",), attacks: Sequence[str] = ATTACKS,
                      transfer: str = TRANSFER, steps: int = 10, rel_tol: float = REL_TOL,
                      log: Callable[[str], None] | None = None, record: list | None = None,
                      device: str = "cpu") -> dict:
    """``{profile: {front_end: {attack: summarize_cell(...)}}}``: for each seed s, the clean run, the noise
    search and each attack's search, all with SLAM seed s (the RANSAC seed), so an attack and its control are
    paired by seed. Runs live under ``runs_dir`` and are reused when their key matches; perturbations go through
    the bank, so searches that visit the same log-eps grid point share it. ``log`` gets one line per run;
    ``record`` (a list) gets each run's out_dir, code version and commit, for a notebook's provenance scrap;
    gradients are computed on ``device``."""
    from advslam.study.experiment import run_experiment
    from advslam.slam.config import SlamConfig
    from advslam.study.notebook import run_provenance

    bad = [a for a in attacks if a not in ATTACKS]
    if bad or not attacks:
        raise ConfigError(f"attacks {list(attacks)!r}: unknown {bad}; choose from {', '.join(ATTACKS)}")
    if not seeds or frames < 2:
        raise ConfigError(f"seeds={list(seeds)!r} / frames={frames}: need >= 1 seed and >= 2 frames")
    seq_dir, base = Path(seq_dir), Path(runs_dir)
    table: dict = {}
    for profile in profiles:
        min_inliers = SlamConfig(profile=profile).min_inliers
        for fe in features:
            factories = attack_factories(fe, steps, transfer)

            def run(cfg, name: str, seed: int, eps: float, profile=profile, fe=fe) -> FrameStats:
                from advslam.attacks.config import AttackConfig

                out = base / seq_dir.name / f"{fe}-n{frames}-s{start}" / profile / name / f"seed{seed}" / f"eps{eps:g}"
                r = run_experiment(seq_dir, cfg or AttackConfig(), out, features=fe, max_frames=frames, start=start,
                                   slam_overrides={"profile": profile, "seed": seed}, progress=False, device=device)
                s = frame_stats(r.out_dir / "frames.csv")
                if record is not None:
                    record.append({"run": f"{profile} {fe} {name} seed{seed} eps{eps:g}", "out_dir": str(r.out_dir),
                                   **run_provenance(r)})
                if log is not None:
                    log(f"{profile:8s} {fe:6s} {name:8s} seed {seed} eps {eps:<8.5g} median {s.median_inliers:6.1f}"
                        f"  p5 {s.p5_inliers:6.1f}  LOST {100 * s.lost_fraction:5.1f} %")
                return s

            clean = [run(None, "clean", s, 0.0) for s in seeds]
            searches: dict[str, list] = {}
            for name in [a for a in ATTACKS if a in attacks]:
                if name not in factories:
                    if log is not None:
                        log(f"{profile} {fe}: no white box for a front end without a network of its own "
                            f"(only {', '.join(LEARNED)}); skipped")
                    continue
                make = factories[name]
                searches[name] = [
                    find_break_point(lambda eps, s=s, make=make, name=name: run(make(eps, s), name, s, eps),
                                     seed=s, rel_tol=rel_tol)
                    for s in seeds]
            noise = searches.get("noise")
            table.setdefault(profile, {})[fe] = {
                name: summarize_cell(points, None if name == "noise" else noise, clean=clean, min_inliers=min_inliers)
                for name, points in searches.items()}
    return table


def _cells(table: dict):
    """(key columns, cell) for every (profile, front end, attack) of :func:`break_point_table`'s table."""
    for profile, by_fe in table.items():
        for fe, cells in by_fe.items():
            for attack, c in cells.items():
                yield {"profile": profile, "features": fe, "attack": attack}, c


def table_rows(table: dict) -> list[dict]:
    """The nested table flattened to one row per (profile, front end, attack), for a notebook's DataFrame."""
    rows = []
    for key, c in _cells(table):
        margin = c.get("margin") or {}
        low, high = c["ci95"] or (None, None)
        rows.append({**key, "eps_star": c["eps_star"], "eps_star_noise": c["eps_star_noise"],
                     "advantage": c["advantage"], "advantage_at_least": c.get("advantage_at_least"),
                     "advantage_lower_bound": c.get("advantage_lower_bound", False),
                     "ci95_low": low, "ci95_high": high, "seeds": len(c["seeds"]),
                     "seeds_broken": sum(e is not None for e in c["eps_star_per_seed"]),
                     "noise_seeds_broken": c.get("noise_seeds_broken"),
                     "nonmonotone_seeds": len(c.get("nonmonotone_seeds", [])),
                     "below_min_seeds": len(c.get("below_min_seeds", [])), "frames": c.get("frames"),
                     "margin_median_inliers": margin.get("median_inliers"),
                     "margin_p5_above_gate": margin.get("p5_inliers_above_gate")})
    return rows


def curve_rows(table: dict) -> list[dict]:
    """Every cell's pooled inlier margin curve as rows (profile, front end, attack, eps, median, p5, LOST %)."""
    return [{**key, **p} for key, c in _cells(table) for p in c["curve"]]


def sentences(rows: Sequence[dict], seq_name: str) -> list[str]:
    """One sentence a row of :func:`table_rows`, numbers from the table: where tracking broke and the
    advantage over the noise control, or the margin left where nothing up to EPS_MAX broke it; with what
    weakens it (fewer than :data:`MIN_FRAMES` frames, a non-monotone response, noise broken on some seeds)."""
    out = []
    for r in rows:
        head = f"{seq_name}, {r['profile']} / {r['features']}, {r['attack']}"
        n = r.get("frames")
        caveats = []
        if n is not None and n < MIN_FRAMES:
            caveats.append(f"over {n} frames one LOST frame is {100 / n:.2g} % LOST")
        if r.get("below_min_seeds"):
            caveats.append(f"{r['below_min_seeds']} seed(s) broke already at the smallest budget: there ε* is an "
                           "upper bound")
        if r.get("nonmonotone_seeds"):
            caveats.append(f"non-monotone on {r['nonmonotone_seeds']} seed(s): a budget broke tracking where a "
                           "larger one did not, so there ε* is the smallest budget seen to break")
        tail = f" ({'; '.join(caveats)})" if caveats else ""
        if r["eps_star"] is None:
            p5 = r["margin_p5_above_gate"]
            out.append(f"{head}: no ε ≤ {EPS_MAX:g} breaks tracking on every seed ({r['seeds_broken']}/{r['seeds']}"
                       f" seeds broke); at ε = {EPS_MAX:g} median inliers {r['margin_median_inliers']}"
                       + (f", 5th percentile {abs(p5):g} {'above' if p5 >= 0 else 'below'} the LOST gate"
                          if p5 is not None else "") + f"{tail}.")
            continue
        if r["attack"] == "noise":
            out.append(f"{head}: ε* = {r['eps_star']:.3g} (mean over {r['seeds']} seeds){tail}.")
        elif r["advantage"] is not None:
            ci = (f" (95 % CI {r['ci95_low']:.3g}–{r['ci95_high']:.3g})" if r["ci95_low"] is not None
                  else " (no CI)")
            if r.get("advantage_lower_bound"):
                out.append(f"{head}: ε* = {r['eps_star']:.3g}; noise broke tracking on {r['noise_seeds_broken']} of "
                           f"{r['seeds']} seeds, so the advantage, counting each unbroken seed at ε = {EPS_MAX:g}, is "
                           f"at least {r['advantage']:.3g}× on average (a bound: no CI){tail}.")
            else:
                out.append(f"{head}: ε* = {r['eps_star']:.3g} against noise {r['eps_star_noise']:.3g}: "
                           f"{r['advantage']:.3g}× advantage{ci}, {r['seeds']} seeds{tail}.")
        else:
            least = r.get("advantage_at_least")
            out.append(f"{head}: ε* = {r['eps_star']:.3g} while noise breaks tracking on no seed up to {EPS_MAX:g}"
                       + (f": advantage ≥ {least:.3g}×" if least is not None else "") + f"{tail}.")
    return out
