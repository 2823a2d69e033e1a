"""White box vs transfer (issue 11, items 1, 2, 5): how close does each attack get to breaking tracking?

:func:`compare` runs, on one sequence, front end and SLAM profile, for every seed s (the attack's seed *and* the
SLAM's RANSAC seed, so every run is paired with the control of the same seed):

- the **white box**: PGD with random start on the front end's own network with the matching loss
  (``feature:FRONT_END:match``), the upper bound a transfer attack is measured against (learned front ends only:
  ORB has no network);
- the **transfer ladder** :data:`LADDER`: FGSM on two real pretrained classifiers and their ensemble, the
  iterative variants (MI-, DI-, TI-FGSM, PGD with random start), mid-layer disruption, a feature surrogate of
  another network;
- the **controls**: luma-matched random signs (``channels="shared"``, the primary control: FGSM's signs agree
  across RGB) and independent random signs;
- the **clean** run (its spread over RANSAC seeds).

Runs go through :func:`advslam.study.experiment.run_experiment` into ``runs_dir/SEQ/FE-PROFILE-nFRAMES-sSTART/ATTACK/
seedS``, so a rerun is read back, not redone; deterministic attacks' bank keys ignore the seed, so the seeds
after the first reuse their gradients and pay only for SLAM. :func:`summarize` turns the per-seed rows into one
row per attack: means with bootstrap 95 % CIs over seeds (:mod:`advslam.report.stats`), and the ratio of median PnP
inliers to the luma-matched control's, per seed and then bootstrapped (pairing removes the RANSAC seed's own
effect). Issue 11's goal is a white-box ratio <= :data:`GOAL_RATIO`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from advslam.attacks.config import AttackConfig
from advslam.errors import ConfigError, EvalError

#: Issue 11's goal: the white box's median inliers at most this fraction of the luma-matched control's.
GOAL_RATIO = 0.10
MNV2 = "tflite:mobilenet_v2_1.0_224_quant"
MNV1 = "tflite:mobilenet_v1_0.75_192_quant"
#: The attack every other one is divided by, and the second control.
CONTROL, NOISE, CLEAN, WHITE_BOX = "noise (luma-matched)", "noise (independent)", "clean", "white box"


class Rung(NamedTuple):
    """One transfer attack: its table name, method, surrogate spec and extra :class:`AttackConfig` fields
    (iterative methods also get the run's ``steps``)."""

    name: str
    method: str
    surrogate: str
    options: dict


_CHEAP = {"resolution": "resize"}  # classifier surrogates at their training size (as benchmarks/breakpoints.py)
#: The default transfer ladder (issue 11, item 2), in the order the issue lists it.
LADDER: tuple[Rung, ...] = (
    Rung("fgsm mnv2", "fgsm", MNV2, _CHEAP),
    Rung("fgsm mnv1", "fgsm", MNV1, _CHEAP),
    Rung("fgsm ensemble", "fgsm", f"ensemble:{MNV2}+{MNV1}", _CHEAP),
    Rung("mifgsm mnv2", "mifgsm", MNV2, _CHEAP),
    Rung("difgsm mnv2", "difgsm", MNV2, _CHEAP),
    Rung("tifgsm mnv2", "tifgsm", MNV2, _CHEAP),
    Rung("pgd mnv2", "pgd", MNV2, {**_CHEAP, "random_start": True}),
    # expanded_conv_6/: the output of MobileNetV2's 7th block, the mid-level map tests/test_transfer.py uses.
    Rung("midlayer mnv2", "fgsm", f"midlayer:{MNV2}@expanded_conv_6/", _CHEAP),
    Rung("fgsm aliked", "fgsm", "feature:aliked", {}),
)
LADDER_NAMES = tuple(r.name for r in LADDER)


def learned_front_ends() -> tuple[str, ...]:
    """Front ends with a network of their own, i.e. with a white box (``feature:NAME``)."""
    from advslam.attacks.feature_surrogate import FEATURE_NETS

    return FEATURE_NETS


def lost_gate(profile: str) -> int:
    """The PnP inliers below which the profile's tracker calls a frame LOST."""
    from advslam.slam.config import SlamConfig

    return SlamConfig(profile=profile).min_inliers


def select_ladder(names: Iterable[str] | None) -> tuple[Rung, ...]:
    """The rungs of :data:`LADDER` named (None: all), in the order given."""
    if names is None:
        return LADDER
    by_name = {r.name: r for r in LADDER}
    names = list(names)
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ConfigError(f"unknown ladder rung(s) {unknown}; choose from {list(LADDER_NAMES)}")
    return tuple(by_name[n] for n in names)


def attacks(*, eps: float, steps: int, seed: int, front_end: str, ladder: Sequence[Rung],
            whitebox: bool = True) -> dict[str, tuple[str, AttackConfig]]:
    """Attack name -> (kind, config) for one seed: clean, the white box, the ladder, the two controls."""
    from advslam.attacks.registry import get_method

    out: dict[str, tuple[str, AttackConfig]] = {CLEAN: ("clean", AttackConfig())}
    if whitebox:
        out[WHITE_BOX] = ("white box", AttackConfig(method="pgd", surrogate=f"feature:{front_end}:match", eps=eps,
                                                    steps=steps, random_start=True, seed=seed))
    for r in ladder:
        extra = {"steps": steps} if get_method(r.method).iterative else {}
        out[r.name] = ("transfer", AttackConfig(method=r.method, surrogate=r.surrogate, eps=eps, seed=seed,
                                                **r.options, **extra))
    out[CONTROL] = ("control", AttackConfig(method="noise", channels="shared", eps=eps, seed=seed))
    out[NOISE] = ("control", AttackConfig(method="noise", eps=eps, seed=seed))
    return out


def run_dirname(name: str) -> str:
    """A run name as a directory name (what the filesystem takes)."""
    return re.sub(r"[^\w.-]+", "_", name)


def _check(seeds: Sequence[int], frames: int, front_end: str, whitebox: bool) -> None:
    if not list(seeds):
        raise ConfigError("seeds=[]: give at least one seed (issue 11 asks for >= 5, e.g. [0, 1, 2, 3, 4])")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ConfigError(f"frames={frames!r}: need a whole number >= 2 (tracking starts on the second frame)")
    if whitebox and front_end not in learned_front_ends():
        raise ConfigError(f"front end {front_end!r} has no network of its own, so there is no white box; use one "
                          f"of {list(learned_front_ends())} or whitebox=False")


def compare(seq_dir: str | Path, *, eps: float = 0.03, steps: int = 10, frames: int = 30, start: int = 0,
            seeds: Sequence[int] = (0, 1, 2, 3, 4), front_end: str = "xfeat", profile: str = "orbslam2",
            ladder: Iterable[str] | None = None, whitebox: bool = True, runs_dir: str | Path = "reports/runs",
            progress: bool = False, device: str = "cpu") -> pd.DataFrame:
    """Run (or read back) every attack of :func:`attacks` and the clean run for every seed; one row per
    (attack, seed) with what each run says about the tracker's margin (see the module docstring)."""
    from advslam.study.breakpoints import frame_stats
    from advslam.study.experiment import run_experiment
    from advslam.study.notebook import run_provenance, sequence_name, surrogate_name

    rungs = select_ladder(ladder)
    seeds = list(seeds)
    _check(seeds, frames, front_end, whitebox)
    base = Path(runs_dir) / Path(seq_dir).name / f"{front_end}-{profile}-n{frames}-s{start}"
    rows = []
    for s in seeds:
        for name, (kind, cfg) in attacks(eps=eps, steps=steps, seed=s, front_end=front_end, ladder=rungs,
                                         whitebox=whitebox).items():
            res = run_experiment(seq_dir, cfg, base / run_dirname(name) / f"seed{s}", features=front_end,
                                 max_frames=frames, start=start, slam_overrides={"profile": profile, "seed": s},
                                 progress=progress, device=device)
            fs = frame_stats(res.out_dir / "frames.csv")
            summary = res.run.get("summary", {})
            rows.append({
                "attack": name, "kind": kind, "method": cfg.method, "surrogate": surrogate_name(cfg.surrogate),
                "eps": 0.0 if cfg.method == "none" else eps, "seed": s,
                "median_inliers": fs.median_inliers, "p5_inliers": fs.p5_inliers,
                "lost_pct": 100 * fs.lost_fraction, "ate_rmse": res.metrics.get("ate_rmse_se3_m"),
                "ssim": summary.get("mean_ssim"),
                # the columns study.glue_runs glues (advslam.study.notebook.GLUE_COLUMNS) and the run's provenance
                "run": name, "sequence": sequence_name(str(seq_dir)), "features": front_end, "profile": profile,
                **{k: res.metrics.get(k) for k in ("ate_mean_origin_m", "ate_rmse_se3_m", "untracked_pct")},
                "attacked_frac": summary.get("attacked_frac"), "gradients": summary.get("gradients"),
                "cached": res.cached, **run_provenance(res), "out_dir": str(res.out_dir)})
    df = pd.DataFrame(rows)
    clean_ate = df[df["kind"] == "clean"].set_index("seed")["ate_mean_origin_m"]
    df["ate_increase_m"] = df["ate_mean_origin_m"] - df["seed"].map(clean_ate)
    return df


def seed_estimate(values: Iterable[Any], prefix: str, bounds: tuple[float, float]) -> dict:
    """Mean with its 95 % t interval over seeds, and the per-seed median and range (missing values, e.g. the
    ATE of a run lost from its start, left out; all missing: NaN)."""
    from advslam.report.stats import mean_ci

    vals = [float(v) for v in values if v is not None and pd.notna(v)]
    if not vals:
        return {f"{prefix}{k}": np.nan for k in ("mean", "ci_low", "ci_high", "median", "min", "max")}
    est = mean_ci(vals, bounds=bounds).as_dict(prefix)
    est.pop(f"{prefix}n")
    return {**est, f"{prefix}median": float(np.median(vals)), f"{prefix}min": min(vals), f"{prefix}max": max(vals)}


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """One row per attack of :func:`compare`'s table, strongest first (lowest ratio to the control): median
    inliers, the per-seed ratio of median inliers to the luma-matched control's, LOST % (each a mean with its
    95 % CI over seeds, and the per-seed median and range), the mean ATE RMSE; the verdict of the attack's
    median inliers against the control's by the one rule (:func:`advslam.report.stats.compare`: a deterministic
    attack against the control's prediction interval, several seeds against Welch's CI) with its minimum
    detectable effect; and ``goal_met`` for the white box: the ratio's whole CI at or below :data:`GOAL_RATIO`
    (None with one seed: no CI)."""
    from advslam.report.stats import NON_NEGATIVE, PERCENT, compare

    need = {"attack", "kind", "method", "surrogate", "seed", "median_inliers", "lost_pct", "ate_rmse"}
    if missing := need - set(df.columns):
        raise ConfigError(f"summarize: the table lacks the columns {sorted(missing)}; pass compare()'s table")
    control = df[df["attack"] == CONTROL].set_index("seed")["median_inliers"]
    if control.empty:
        raise ConfigError(f"summarize: the table has no {CONTROL!r} rows to divide by; pass compare()'s table")
    if (control <= 0).any():
        raise EvalError(f"summarize: the control lost every inlier on seed(s) {list(control[control <= 0].index)}: "
                        "the ratio is undefined; use more frames or a smaller eps")
    out = []
    for name, g in df.groupby("attack", sort=False):
        unpaired = sorted(set(g["seed"]) - set(control.index))
        if unpaired:
            raise ConfigError(f"summarize: attack {name!r} has seed(s) {unpaired} without a control run; "
                              "pair every seed with its control")
        ratio = g["median_inliers"].to_numpy(float) / control.loc[g["seed"]].to_numpy(float)
        row = {"attack": name, "kind": g["kind"].iloc[0], "method": g["method"].iloc[0],
               "surrogate": g["surrogate"].iloc[0], "seeds": len(g),
               **seed_estimate(g["median_inliers"], "median_inliers_", NON_NEGATIVE),
               **seed_estimate(ratio, "ratio_", NON_NEGATIVE), **seed_estimate(g["lost_pct"], "lost_pct_", PERCENT),
               "ate_rmse_mean": g["ate_rmse"].astype(float).mean()}
        cmp = compare(g["median_inliers"].astype(float).tolist(), control.astype(float).tolist())
        row.update({"verdict": cmp.verdict, "single_run": cmp.single, "verdict_reason": cmp.reason,
                    "interval_low": None if cmp.interval is None else cmp.interval.low,
                    "interval_high": None if cmp.interval is None else cmp.interval.high,
                    "mde_inliers": cmp.mde})
        row["goal_met"] = ((None if len(g) < 2 else bool(row["ratio_ci_high"] <= GOAL_RATIO))
                           if row["kind"] == "white box" else None)
        out.append(row)
    return pd.DataFrame(out).sort_values("ratio_mean", kind="stable").reset_index(drop=True)


#: compare()'s verdict on median inliers -> the sentence's words (fewer inliers is the attack working).
_VERDICT_WORDS = {"smaller": "beyond noise", "larger": "weaker than noise (leaves more inliers)",
                  "no effect": "no effect beyond noise"}


def sentences(summary: pd.DataFrame, where: str) -> list[str]:
    """One sentence per white-box or transfer attack of :func:`summarize`'s table, quoting its columns: the
    ratio of median inliers to the luma-matched control's (mean, 95 % CI, per-seed median and range), LOST %
    likewise, and the verdict of :func:`summarize` with the interval it read and, for "no effect", the smallest
    change it could have seen; ``where`` names the sequence, front end, profile and eps."""
    out = []
    for r in summary.itertuples():
        if r.kind not in ("white box", "transfer"):
            continue
        many = r.seeds >= 2
        ci = f" [{r.ratio_ci_low:.3g}, {r.ratio_ci_high:.3g}]" if many else ""
        spread = (f" (per seed median {r.ratio_median:.3g}, range {r.ratio_min:.3g}–{r.ratio_max:.3g})"
                  if many else "")
        lost = (f"{r.lost_pct_mean:.1f} % LOST [{r.lost_pct_ci_low:.1f}, {r.lost_pct_ci_high:.1f}] (per seed median "
                f"{r.lost_pct_median:.1f}, range {r.lost_pct_min:.1f}–{r.lost_pct_max:.1f})" if many else
                f"{r.lost_pct_mean:.1f} % LOST")
        if r.verdict == "no verdict":
            said = f"no verdict ({r.verdict_reason})"
        else:
            said = _VERDICT_WORDS[r.verdict]
            rule = ("against the control's 95 % prediction interval for one run"
                    f" [{r.interval_low:.1f}, {r.interval_high:.1f}] inliers" if r.single_run else
                    f"attack − control {r.interval_low:+.1f} to {r.interval_high:+.1f} inliers (Welch 95 % CI)")
            said = f"**{said}** ({rule}"
            said += (f"; it could have seen a change of ±{r.mde_inliers:.1f} inliers)" if r.verdict == "no effect"
                     else ")")
        goal = ""
        if r.kind == "white box":
            goal = ("; goal ≤ {g:g}: no verdict (one seed)" if r.goal_met is None else
                    "; goal ≤ {g:g} met (the whole CI)" if r.goal_met else
                    "; goal ≤ {g:g} not met (CI up to {h:.3g})").format(g=GOAL_RATIO, h=r.ratio_ci_high)
        out.append(f"{r.attack} ({r.kind}), {where}: median inliers {r.ratio_mean:.3g}{ci} of the luma-matched "
                   f"control's{spread}, {lost}, {r.seeds} seeds: {said}{goal}")
    return out
