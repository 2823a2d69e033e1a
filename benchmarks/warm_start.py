"""Benchmark: does a warm-started white box with fewer steps break tracking as the cold PGD-10 does, for less?

Issue 29 asks the white box to cost at most 3x a clean run without getting weaker. Consecutive frames are
nearly the same image, so PGD on frame i may start from frame i-1's perturbation (``AttackConfig(warm_start=
True)``) and take fewer steps. This runs, on one sequence window, front end and profile, for every seed:

- the clean run, and the luma-matched noise control of the same eps (the floor);
- the cold white box: PGD with random start on the front end's own match loss, ``--cold-steps`` steps (10);
- the warm white box at each of ``--warm-steps`` (the first frame from the same random start);

and prints per attack the LOST % and median inliers (mean, 95 % t interval over seeds, and the verdict of
``advslam.report.stats.compare`` against the cold white box), the gradients and the wall time per frame as a
multiple of the clean run's. Choose the steps on one window (``--start``) and judge them on another: the
attack's settings are tuned outside the frames that are scored.

Measured (this 2-core machine, 2026-12-21; the tuning window, fr1_xyz head frames 100-139, xfeat/orbslam2,
eps 0.03, seeds 0 and 1: ``python benchmarks/warm_start.py fr1_xyz_head150 --frames 40 --start 100 --seeds 0 1``):
the cold PGD-10 loses 95 and 90 % of the frames (median inliers 0), the warm PGD-2, -3 and -5 none (median
inliers 156-184, noise 306, clean 400). A warm start keeps consecutive perturbations alike, so consecutive
frames keep matching each other: the very thing the match loss's independent per-frame displacement exists to
break (:mod:`advslam.attacks.matchloss`). Not adopted, and not judged on other frames (nothing to carry there).

Usage: ``OMP_NUM_THREADS=2 python benchmarks/warm_start.py [SEQ] [--frames 40] [--start 100] [--seeds 0 1]
[--eps 0.03] [--warm-steps 2 3 5] [--profile orbslam2] [--out DIR]``. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from advslam.attacks.config import AttackConfig
from advslam.report.stats import NON_NEGATIVE, PERCENT, compare, mean_ci
from advslam.study.breakpoints import frame_stats
from advslam.study.experiment import run_experiment
from advslam.study.notebook import resolve_sequence


def attacks(front_end: str, eps: float, cold_steps: int, warm_steps: list[int], seed: int) -> dict[str, AttackConfig]:
    spec = f"feature:{front_end}:match"
    out = {"clean": AttackConfig(),
           "noise (luma-matched)": AttackConfig(method="noise", channels="shared", eps=eps, seed=seed),
           f"cold pgd-{cold_steps}": AttackConfig(method="pgd", surrogate=spec, eps=eps, steps=cold_steps,
                                                  random_start=True, seed=seed)}
    for k in warm_steps:
        out[f"warm pgd-{k}"] = AttackConfig(method="pgd", surrogate=spec, eps=eps, steps=k, random_start=True,
                                            warm_start=True, seed=seed)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", nargs="?", default="fr1_rpy_head200")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--start", type=int, default=100)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--eps", type=float, default=0.03)
    ap.add_argument("--cold-steps", type=int, default=10)
    ap.add_argument("--warm-steps", type=int, nargs="+", default=[2, 3, 5])
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--profile", default="orbslam2")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    seq = resolve_sequence(args.seq)
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.out or tmp)
        for s in args.seeds:
            for name, cfg in attacks(args.features, args.eps, args.cold_steps, args.warm_steps, s).items():
                out = base / name.replace(" ", "_").replace("(", "").replace(")", "") / f"seed{s}"
                t = time.perf_counter()
                res = run_experiment(seq, cfg, out, features=args.features, max_frames=args.frames,
                                     start=args.start, slam_overrides={"profile": args.profile, "seed": s},
                                     progress=False)
                wall = time.perf_counter() - t
                fs = frame_stats(res.out_dir / "frames.csv")
                rows.setdefault(name, []).append({
                    "seed": s, "lost_pct": 100 * fs.lost_fraction, "median_inliers": fs.median_inliers,
                    "ate_rmse_m": res.metrics.get("ate_rmse_se3_m"), "wall_s": wall, "cached": res.cached,
                    "gradients": res.run["summary"].get("gradients", 0)})
                print(f"{name:22s} seed {s}: LOST {100 * fs.lost_fraction:5.1f} %  median inliers "
                      f"{fs.median_inliers:6.1f}  {wall:6.1f} s{' (cached)' if res.cached else ''}", flush=True)
    clean_s = float(np.mean([r["wall_s"] for r in rows["clean"]]))
    cold = rows[f"cold pgd-{args.cold_steps}"]
    summary = {}
    for name, rs in rows.items():
        lost, inl = [r["lost_pct"] for r in rs], [r["median_inliers"] for r in rs]
        s = {"lost_pct": mean_ci(lost, bounds=PERCENT).as_dict(), "median_inliers": mean_ci(inl, bounds=NON_NEGATIVE)
             .as_dict(), "x_clean": float(np.mean([r["wall_s"] for r in rs])) / clean_s,
             "gradients_per_frame": float(np.mean([r["gradients"] for r in rs])) / args.frames}
        if name.startswith("warm"):
            for metric, vals in (("lost_pct", lost), ("median_inliers", inl)):
                c = compare(vals, [r[metric] for r in cold])
                s[f"{metric}_vs_cold"] = {"verdict": c.verdict, "mde": c.mde, "reason": c.reason,
                                          "interval": None if c.interval is None else c.interval.as_dict()}
        summary[name] = s
        print(f"{name:22s} LOST {s['lost_pct']['mean']:5.1f} % [{s['lost_pct']['ci_low']:.1f}, "
              f"{s['lost_pct']['ci_high']:.1f}]  median inliers {s['median_inliers']['mean']:6.1f}  "
              f"{s['x_clean']:.2f}x clean  {s['gradients_per_frame']:.1f} gradients/frame")
    print(json.dumps({"sequence": seq.name, "frames": args.frames, "start": args.start, "seeds": args.seeds,
                      "eps": args.eps, "features": args.features, "profile": args.profile, "runs": rows,
                      "summary": summary}, default=float))


if __name__ == "__main__":
    main()
