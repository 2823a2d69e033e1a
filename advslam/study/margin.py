"""Why did the study see 76 %? The margin hypothesis (issue 30 §2), measured.

Hypothesis: a black-box perturbation breaks a SLAM only where its margin is thin, and noise of the same budget then
breaks it too. :func:`compare` varies the margin one factor at a time from the study's system class (the
``orbslam2`` profile, 1000 keypoints, relocalisation on, :func:`settings`): the SLAM profile, the keypoint budget,
relocalisation off (the study's "lost, never recovered"); and where the attack strikes: from each of ``starts``
(frame 0 is map initialisation, a young map; a later start an established one). Per setting and start, over
``seeds`` (the SLAM's RANSAC seed and the noise's): the clean run, the study's black box (FGSM on the pretrained
MobileNetV2) and the luma-matched noise control of the same budget.

:func:`summarize` gives per (setting, start) the clean run's inlier margin above the LOST gate (its median and 5th
percentile of PnP inliers minus the profile's ``min_inliers``), and attack − noise in LOST % and ATE RMSE by the one
rule (:func:`advslam.report.stats.compare`: interval and verdict, with the minimum detectable effect); with the PnP
inliers of the frames where tracking was lost. :func:`advslam.report.figures.margin_figure` plots effect against
margin.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from advslam.attacks.config import AttackConfig
from advslam.errors import ConfigError

CLEAN, ATTACK, CONTROL = "clean", "fgsm (transfer)", "noise (luma-matched)"
TRANSFER_SURROGATE = "tflite:mobilenet_v2_1.0_224_quant"


def settings(profiles: Sequence[str] = ("orbslam2", "full", "vo"), top_ks: Sequence[int] = (1000, 4096, 500, 250),
             relocalization_off: bool = True) -> dict[str, dict]:
    """Name -> SLAM overrides: the base (:data:`BASE`), then one factor changed at a time."""
    from advslam.slam.profiles import PROFILES

    bad = [p for p in profiles if p not in PROFILES]
    if bad:
        raise ConfigError(f"unknown profile(s) {bad}; choose from {list(PROFILES)}")
    if any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in top_ks):
        raise ConfigError(f"top_ks={list(top_ks)!r}: give whole numbers of keypoints >= 1")
    out = {"orbslam2 k1000": {"profile": "orbslam2", "top_k": 1000}}
    for p in profiles:
        out.setdefault(f"{p} k1000", {"profile": p, "top_k": 1000})
    for k in top_ks:
        out.setdefault(f"orbslam2 k{k}", {"profile": "orbslam2", "top_k": int(k)})
    if relocalization_off:
        out["orbslam2 k1000 no reloc"] = {"profile": "orbslam2", "top_k": 1000, "use_relocalization": False}
    return out


def attacks(*, eps: float, seed: int) -> dict[str, AttackConfig]:
    """Attack name -> config for one seed: clean, the study's transfer FGSM (deterministic), the control."""
    return {CLEAN: AttackConfig(),
            ATTACK: AttackConfig(method="fgsm", surrogate=TRANSFER_SURROGATE, resolution="resize", eps=eps),
            CONTROL: AttackConfig(method="noise", channels="shared", eps=eps, seed=seed)}


def lost_inliers(frames_csv: str | Path) -> list[float]:
    """The PnP inliers of the frames where tracking was lost (the first LOST frame of each loss)."""
    df = pd.read_csv(frames_csv)
    lost = df["state"].eq("LOST")
    first = lost & ~lost.shift(1, fill_value=False)
    return df.loc[first, "n_inliers"].astype(float).tolist()


def compare(seq_dir: str | Path, *, starts: Sequence[int] = (0, 100), frames: int = 30, eps: float = 0.1,
            seeds: Sequence[int] = (0, 1, 2, 3, 4), features: str = "xfeat", grid: dict[str, dict] | None = None,
            runs_dir: str | Path = "reports/runs", device: str = "cpu") -> pd.DataFrame:
    """One row per (setting, start, attack, seed): LOST %, ATE RMSE, median and 5th-percentile inliers, the inliers
    at each loss, and the run's provenance."""
    from advslam.study.breakpoints import frame_stats
    from advslam.study.experiment import run_experiment
    from advslam.study.notebook import run_provenance, sequence_name
    from advslam.study.whitebox import run_dirname

    grid = settings() if grid is None else grid
    seeds = list(seeds)
    if not seeds:
        raise ConfigError("seeds=[]: give at least one seed (five or more for a finding)")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ConfigError(f"frames={frames!r}: need a whole number >= 2")
    rows = []
    for name, slam in grid.items():
        for start in starts:
            base = Path(runs_dir) / Path(seq_dir).name / f"margin-{features}-n{frames}-s{start}" / run_dirname(name)
            for s in seeds:
                for attack, cfg in attacks(eps=eps, seed=s).items():
                    res = run_experiment(seq_dir, cfg, base / run_dirname(attack) / f"seed{s}", features=features,
                                         max_frames=frames, start=start, slam_overrides={**slam, "seed": s},
                                         progress=False, device=device)
                    fs = frame_stats(res.out_dir / "frames.csv")
                    rows.append({"setting": name, "start": start, "attack": attack, "seed": s,
                                 "lost_pct": 100 * fs.lost_fraction, "median_inliers": fs.median_inliers,
                                 "p5_inliers": fs.p5_inliers, "ate_rmse": res.metrics.get("ate_rmse_se3_m"),
                                 "lost_at_inliers": lost_inliers(res.out_dir / "frames.csv"),
                                 "method": cfg.method, "eps": 0.0 if cfg.method == "none" else eps,
                                 "run": f"{name} s{start} {attack} seed{s}", "sequence": sequence_name(str(seq_dir)),
                                 "features": features, "profile": slam["profile"],
                                 **{k: res.metrics.get(k) for k in ("ate_mean_origin_m", "ate_rmse_se3_m",
                                                                     "untracked_pct")},
                                 **run_provenance(res), "out_dir": str(res.out_dir)})
    return pd.DataFrame(rows)


def _gate(setting_rows: pd.DataFrame, grid: dict[str, dict] | None) -> int:
    from advslam.slam.config import SlamConfig

    name = setting_rows["setting"].iloc[0]
    slam = (grid or {}).get(name) or {"profile": setting_rows["profile"].iloc[0]}
    return SlamConfig(**{k: v for k, v in slam.items() if k != "seed"}).min_inliers


def summarize(df: pd.DataFrame, grid: dict[str, dict] | None = None) -> pd.DataFrame:
    """One row per (setting, start): the clean margin above the LOST gate (median and 5th percentile of inliers
    minus ``min_inliers``, means over seeds), the attack's and the control's LOST % and ATE, and attack − control by
    the one rule (verdict, interval, MDE) for LOST % and for ATE."""
    from advslam.report.stats import compare as verdict

    need = {"setting", "start", "attack", "seed", "lost_pct", "median_inliers", "p5_inliers", "ate_rmse"}
    if missing := need - set(df.columns):
        raise ConfigError(f"summarize: the table lacks {sorted(missing)}; pass compare()'s table")
    out = []
    for (name, start), g in df.groupby(["setting", "start"], sort=False):
        by = {a: h for a, h in g.groupby("attack")}
        if not {CLEAN, ATTACK, CONTROL} <= set(by):
            raise ConfigError(f"summarize: setting {name!r} start {start} lacks one of {CLEAN!r}, {ATTACK!r}, "
                              f"{CONTROL!r}")
        gate = _gate(g, grid)
        clean, atk, ctl = by[CLEAN], by[ATTACK], by[CONTROL]
        row = {"setting": name, "start": int(start), "seeds": int(clean["seed"].nunique()), "gate": gate,
               "margin_median": float(clean["median_inliers"].mean() - gate),
               "margin_p5": float(clean["p5_inliers"].mean() - gate),
               "clean_lost_pct": float(clean["lost_pct"].mean()),
               "attack_lost_pct": float(atk["lost_pct"].mean()), "control_lost_pct": float(ctl["lost_pct"].mean()),
               "attack_ate": float(atk["ate_rmse"].astype(float).mean()),
               "control_ate": float(ctl["ate_rmse"].astype(float).mean()),
               "lost_at_inliers": sorted(float(v) for vs in pd.concat([atk, ctl])["lost_at_inliers"] for v in vs)}
        row["effect_lost_pct"] = row["attack_lost_pct"] - row["control_lost_pct"]
        for col, key in (("lost_pct", "lost"), ("ate_rmse", "ate")):
            a = atk[col].astype(float).dropna().tolist()
            c = ctl[col].astype(float).dropna().tolist()
            if not a or not c:
                row.update({f"{key}_verdict": "no verdict", f"{key}_mde": np.nan})
                continue
            cmp = verdict(a, c)
            row.update({f"{key}_verdict": cmp.verdict, f"{key}_mde": cmp.mde, f"{key}_single": cmp.single,
                        f"{key}_interval_low": None if cmp.interval is None else cmp.interval.low,
                        f"{key}_interval_high": None if cmp.interval is None else cmp.interval.high,
                        f"{key}_reason": cmp.reason})
        out.append(row)
    return pd.DataFrame(out)


_WORDS = {"larger": "more than noise", "smaller": "less than noise", "no effect": "no effect beyond noise"}


def sentences(summary: pd.DataFrame, where: str) -> list[str]:
    """One sentence per (setting, start): the clean margin, LOST % of attack and control, and the verdict on LOST %
    (with its MDE when "no effect")."""
    out = []
    for r in summary.itertuples():
        v = r.lost_verdict
        said = _WORDS.get(v, f"no verdict ({getattr(r, 'lost_reason', '') or 'no spread'})")
        if v == "no effect" and pd.notna(r.lost_mde):
            said += f" (smallest change it could have seen ±{r.lost_mde:.1f} points of LOST %)"
        out.append(f"{r.setting}, from frame {r.start}, {where}: clean margin {r.margin_p5:+.0f} inliers above the "
                   f"LOST gate at the 5th percentile ({r.margin_median:+.0f} at the median); the transfer FGSM loses "
                   f"{r.attack_lost_pct:.1f} % of frames, noise {r.control_lost_pct:.1f} %, clean "
                   f"{r.clean_lost_pct:.1f} % ({r.seeds} seed{'s' if r.seeds != 1 else ''}): **{said}**; ATE RMSE "
                   f"{r.attack_ate:.4g} m against noise's {r.control_ate:.4g} m: "
                   f"{_WORDS.get(r.ate_verdict, 'no verdict')}")
    return out
