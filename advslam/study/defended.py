"""Defenses against attackers who know them (issue 31): for each input defense of the SLAM, the clean run, the
luma-matched noise control and each attacker, every one through the same defense.

Threat models, in :func:`attackers`' order:

- ``transfer``: the study's black box, FGSM on a pretrained ImageNet classifier, computed without the defense;
- ``white box``: PGD with random start on the front end's own match loss, computed without the defense (the
  attacker does not know it is there);
- ``adaptive white box``: the same PGD differentiated *through* the defense (BPDA, EOT over ``eot`` draws for a
  randomised defense: :mod:`advslam.defenses.adaptive`).

:func:`compare` runs (or reads back) every (defense, attacker, seed) into
``runs_dir/SEQ/FE-PROFILE-nN-sS/DEFENSE/ATTACKER/seedS``; :func:`summarize` gives per (defense, attacker) the LOST %,
median inliers and ATE over seeds with 95 % t intervals, the verdict of median inliers against the noise control
under the same defense (:func:`advslam.report.stats.compare`), and each defense's clean cost against no defense.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from advslam.attacks.config import AttackConfig
from advslam.errors import ConfigError

NONE = "none"
CLEAN, NOISE, TRANSFER, WHITE_BOX, ADAPTIVE = ("clean", "noise (luma-matched)", "transfer", "white box",
                                                "adaptive white box")
TRANSFER_SURROGATE = "tflite:mobilenet_v2_1.0_224_quant"


def attackers(*, eps: float, steps: int, seed: int, front_end: str, defended: bool, eot: int | None) -> dict:
    """Attacker name -> AttackConfig for one seed under one defense (``defended``: not the undefended SLAM, so
    the adaptive attacker exists)."""
    wb = dict(method="pgd", surrogate=f"feature:{front_end}:match", eps=eps, steps=steps, random_start=True, seed=seed)
    out = {CLEAN: AttackConfig(),
           NOISE: AttackConfig(method="noise", channels="shared", eps=eps, seed=seed),
           TRANSFER: AttackConfig(method="fgsm", surrogate=TRANSFER_SURROGATE, resolution="resize", eps=eps),
           WHITE_BOX: AttackConfig(**wb)}
    if defended:
        out[ADAPTIVE] = AttackConfig(**wb, adaptive=True, eot=eot)
    return out


def check(defenses: Sequence[str], seeds: Sequence[int], frames: int) -> list[str]:
    """The defense specs in canonical form (``none`` first), or one ConfigError naming what is off."""
    from advslam.defenses import parse_defense

    if not list(seeds):
        raise ConfigError("seeds=[]: give at least one seed (five or more for a finding)")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ConfigError(f"frames={frames!r}: need a whole number >= 2")
    specs = [NONE]
    for d in defenses:
        p = parse_defense(d)
        if p is not None and p.spec not in specs:
            specs.append(p.spec)
    return specs


def compare(seq_dir: str | Path, *, defenses: Sequence[str], eps: float = 0.03, steps: int = 10, frames: int = 30,
            start: int = 0, seeds: Sequence[int] = (0, 1, 2, 3, 4), front_end: str = "xfeat",
            profile: str = "orbslam2", eot: int | None = None, runs_dir: str | Path = "reports/runs",
            device: str = "cpu") -> pd.DataFrame:
    """One row per (defense, attacker, seed) with the run's margin, LOST %, ATE and provenance."""
    from advslam.study.breakpoints import frame_stats
    from advslam.study.experiment import run_experiment
    from advslam.study.notebook import run_provenance, sequence_name, surrogate_name
    from advslam.study.whitebox import run_dirname

    specs = check(defenses, seeds, frames)
    base = Path(runs_dir) / Path(seq_dir).name / f"{front_end}-{profile}-n{frames}-s{start}"
    rows = []
    for spec in specs:
        slam = {"profile": profile, **({} if spec == NONE else {"defense": spec})}
        for s in seeds:
            for name, cfg in attackers(eps=eps, steps=steps, seed=s, front_end=front_end, defended=spec != NONE,
                                       eot=eot).items():
                res = run_experiment(seq_dir, cfg, base / run_dirname(spec) / run_dirname(name) / f"seed{s}",
                                     features=front_end, max_frames=frames, start=start,
                                     slam_overrides={**slam, "seed": s}, progress=False, device=device)
                fs = frame_stats(res.out_dir / "frames.csv")
                rows.append({"defense": spec, "attacker": name, "method": cfg.method,
                             "surrogate": surrogate_name(cfg.surrogate), "eps": 0.0 if cfg.method == "none" else eps,
                             "seed": s, "median_inliers": fs.median_inliers, "lost_pct": 100 * fs.lost_fraction,
                             "sequence": sequence_name(str(seq_dir)), "features": front_end, "profile": profile,
                             "run": f"{spec} {name} s{s}",
                             **{k: res.metrics.get(k) for k in ("ate_mean_origin_m", "ate_rmse_se3_m",
                                                                 "untracked_pct")},
                             "ssim": res.run.get("summary", {}).get("mean_ssim"),
                             "gradients": res.run.get("summary", {}).get("gradients"),
                             **run_provenance(res), "out_dir": str(res.out_dir)})
    return pd.DataFrame(rows)


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (defense, attacker): LOST %, median inliers and ATE RMSE (mean and 95 % t interval over seeds),
    the verdict of median inliers against the noise control under the same defense, and for the clean rows the
    defense's cost: its clean median inliers and ATE minus the undefended clean run's."""
    from advslam.report.stats import NON_NEGATIVE, PERCENT
    from advslam.report.stats import compare as verdict
    from advslam.study.whitebox import seed_estimate

    need = {"defense", "attacker", "seed", "median_inliers", "lost_pct", "ate_rmse_se3_m"}
    if missing := need - set(df.columns):
        raise ConfigError(f"summarize: the table lacks {sorted(missing)}; pass compare()'s table")
    clean0 = df[(df["defense"] == NONE) & (df["attacker"] == CLEAN)]
    out = []
    for (spec, name), g in df.groupby(["defense", "attacker"], sort=False):
        row = {"defense": spec, "attacker": name, "seeds": len(g)}
        for col, bounds in (("lost_pct", PERCENT), ("median_inliers", NON_NEGATIVE), ("ate_rmse_se3_m", NON_NEGATIVE)):
            row.update(seed_estimate(g[col], f"{col}_", bounds))
        control = df[(df["defense"] == spec) & (df["attacker"] == NOISE)]["median_inliers"].astype(float).tolist()
        if name not in (CLEAN, NOISE) and control:
            c = verdict(g["median_inliers"].astype(float).tolist(), control)
            row.update({"verdict": c.verdict, "verdict_reason": c.reason, "mde_inliers": c.mde})
        if name == CLEAN and not clean0.empty:
            row["clean_inliers_change"] = float(g["median_inliers"].mean() - clean0["median_inliers"].mean())
            row["clean_ate_change_m"] = float(g["ate_rmse_se3_m"].mean() - clean0["ate_rmse_se3_m"].mean())
        out.append(row)
    return pd.DataFrame(out)


def defender_lines(summary: pd.DataFrame) -> list[str]:
    """What a defender should take from :func:`summarize`'s table, in its numbers: per defense, what the adaptive
    white box still breaks against what the white box breaks undefended, and what the defense costs a clean run."""
    g = summary.set_index(["defense", "attacker"])
    if (NONE, WHITE_BOX) not in g.index:
        return []
    base = g.loc[(NONE, WHITE_BOX)]
    rows = []
    for spec in dict.fromkeys(summary["defense"]):
        if spec == NONE or (spec, ADAPTIVE) not in g.index:
            continue
        a, clean = g.loc[(spec, ADAPTIVE)], g.loc[(spec, CLEAN)] if (spec, CLEAN) in g.index else None
        cost = ("" if clean is None or pd.isna(clean.get("clean_ate_change_m")) else
                f", at a clean cost of {clean['clean_ate_change_m']:+.4f} m ATE RMSE")
        rows.append((a["lost_pct_mean"], f"{spec}: the adaptive white box loses {a['lost_pct_mean']:.1f} % of frames "
                     f"(undefended, the white box: {base['lost_pct_mean']:.1f} %){cost}"))
    if not rows:
        return []
    best = min(rows)
    return [f"Against an attacker who knows it, the input defense that leaves fewest frames LOST is {best[1]}; "
            + "; ".join(r for _, r in rows if r != best[1]) + "." if len(rows) > 1 else
            f"Against an attacker who knows it: {best[1]}."]


_WORDS = {"smaller": "fewer inliers than noise", "larger": "more inliers than noise", "no effect": "no effect beyond noise"}


def sentences(summary: pd.DataFrame, where: str, *, steps: int, eot: int | None) -> list[str]:
    """One sentence per defense: its clean cost, and per attacker the LOST % and the verdict against noise under the
    same defense; with how strongly the adaptive attacker tried."""
    from advslam.defenses import parse_defense
    from advslam.defenses.adaptive import DEFAULT_EOT

    out = []
    for spec, g in summary.groupby("defense", sort=False):
        g = g.set_index("attacker")
        parts = []
        if spec != NONE and CLEAN in g.index and pd.notna(g.loc[CLEAN].get("clean_ate_change_m", np.nan)):
            c = g.loc[CLEAN]
            parts.append(f"clean cost {c['clean_ate_change_m']:+.4f} m ATE RMSE, {c['clean_inliers_change']:+.0f} "
                         "median inliers")
        for name in (TRANSFER, WHITE_BOX, ADAPTIVE):
            if name not in g.index:
                continue
            r = g.loc[name]
            said = _WORDS.get(r.get("verdict"), f"no verdict ({r.get('verdict_reason') or 'no control'})")
            extra = ""
            if r.get("verdict") == "no effect" and pd.notna(r.get("mde_inliers")):
                extra = f", smallest change it could have seen ±{r['mde_inliers']:.0f} inliers"
            ci = (f" [{r['lost_pct_ci_low']:.1f}, {r['lost_pct_ci_high']:.1f}]" if r["seeds"] >= 2 else "")
            parts.append(f"{name} {r['lost_pct_mean']:.1f} % LOST{ci}, **{said}**{extra}")
        tried = (f"; the adaptive attacker: PGD-{steps} with random start through the defense"
                 + (f", EOT over {eot or DEFAULT_EOT} draws" if parse_defense(spec).randomized else "")
                 if spec != NONE else "")
        n = int(g["seeds"].max())
        out.append(f"{where}, defense {spec} ({n} seed{'s' if n != 1 else ''}): " + "; ".join(parts) + tried + ".")
    return out
