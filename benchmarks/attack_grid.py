"""The attacked-run grid on one sequence: baseline, FGSM All-frames at the study's five budgets beside the
random-sign control (three seeds), Rate 1/2 and 1/3, Time-Adaptive and Spatially-Adaptive at 0.10, depth and
rgbd at 0.05. Prints a Markdown table; the last line is one JSON object with every row.

    python benchmarks/attack_grid.py [SEQ_DIR] [--features xfeat] [--out reports/grid] [--max-frames N]

Defaults: the shared fr1_xyz head, the shared TFLite MobileNetV2 as surrogate, the shared yolo-fastest
detector. Runs are cached (a second call reuses finished runs and the perturbation bank).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from advslam.demo import default_surrogate
from advslam.experiment import AttackConfig, run_experiment
from advslam.paths import shared_dir

STUDY_EPS = (0.005, 0.05, 0.10, 0.15, 0.30)
NOISE_SEEDS = (0, 1, 2)


def grid(surrogate: str, detector: str) -> list[tuple[str, AttackConfig]]:
    g: list[tuple[str, AttackConfig]] = [("baseline", AttackConfig())]
    for eps in STUDY_EPS:
        g.append((f"fgsm all eps={eps:g}", AttackConfig(method="fgsm", surrogate=surrogate, eps=eps)))
        for s in NOISE_SEEDS:
            g.append((f"noise all eps={eps:g}", AttackConfig(method="noise", eps=eps, seed=s)))
    for rate in ("1/2", "1/3"):
        g.append((f"fgsm rate {rate} eps=0.1",
                  AttackConfig(method="fgsm", surrogate=surrogate, eps=0.10, schedule="rate", rate=rate)))
    g.append(("fgsm time eps=0.1", AttackConfig(method="fgsm", surrogate=surrogate, eps=0.10, schedule="time")))
    g.append(("fgsm spatial eps=0.1", AttackConfig(method="fgsm", surrogate=surrogate, eps=0.10,
                                                    schedule="spatial", detector=detector)))
    for mod in ("depth", "rgbd"):
        g.append((f"fgsm {mod} eps=0.05", AttackConfig(method="fgsm", surrogate=surrogate, eps=0.05, modality=mod)))
    return g


def main(argv: list[str] | None = None) -> int:
    root = shared_dir()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dir", nargs="?",
                    default=str(root / "data/tum/rgbd_dataset_freiburg1_xyz_head150") if root else None)
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--out", default="reports/grid")
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args(argv)
    if args.seq_dir is None:
        ap.error("no sequence given and ADVSLAM_SHARED is not set")
    det = f"darknet:{root / 'models/detect/yolo-fastest-1.1-xl.cfg'}:{root / 'models/detect/yolo-fastest-1.1-xl.weights'}"
    rows = []
    for name, att in grid(default_surrogate(), det):
        res = run_experiment(args.seq_dir, att, Path(args.out) / args.features / att.label,
                             features=args.features, max_frames=args.max_frames, progress=False)
        m, s = res.metrics, res.run["summary"]
        rows.append({"run": name, "ate_mean_origin_m": m["ate_mean_origin_m"], "ate_rmse_se3_m": m["ate_rmse_se3_m"],
                     "untracked_pct": m["untracked_pct"], "median_inliers": s["median_inliers"],
                     "attacked_frac": s["attacked_frac"], "grey_rel_eps": s.get("mean_grey_rel_eps", np.nan)})
        print(f"{name:28s} ate_mean_origin={m['ate_mean_origin_m']:.4f} rmse={m['ate_rmse_se3_m']:.4f} "
              f"untracked={m['untracked_pct']:.1f}% inliers={s['median_inliers']:.0f}", file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    # Seeds of the same run collapse into mean and spread (std over seeds; 0 for single runs).
    agg = df.groupby("run", sort=False).agg(["mean", "std", "count"])
    table = pd.DataFrame({"n_seeds": agg[("ate_mean_origin_m", "count")]})
    for k in ("ate_mean_origin_m", "ate_rmse_se3_m", "untracked_pct", "median_inliers", "attacked_frac",
              "grey_rel_eps"):
        table[k] = agg[(k, "mean")]
        if k.startswith("ate") or k == "untracked_pct":
            table[k + "_std"] = agg[(k, "std")].fillna(0.0)
    print(table.to_string(float_format=lambda v: f"{v:.4f}"))
    print(json.dumps(table.reset_index().to_dict(orient="records")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
