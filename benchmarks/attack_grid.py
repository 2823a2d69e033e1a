"""The attacked-run grid on one sequence: baseline, FGSM All-frames at the study's five budgets beside the
random-sign control (three seeds) and a random-weights surrogate (at 0.10 and 0.30), Rate 1/2 and 1/3,
Time-Adaptive and Spatially-Adaptive at 0.10, depth and rgbd at 0.05. Prints a Markdown table (also written
to ``--table``); the last line is one JSON object with every row.

    python benchmarks/attack_grid.py [SEQ_DIR] [--features xfeat] [--out reports/runs] [--max-frames 150]

Defaults: the shared fr1_xyz head, the shared TFLite MobileNetV2 as surrogate, the shared yolo-fastest
detector. Runs are cached in the notebooks' layout (a second call, or `advslam batch params/offline.yaml`,
reuses finished runs; the perturbation bank is shared too).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from advslam.attacks import STUDY_EPS
from advslam.study.demo import default_surrogate
from advslam.attacks.config import AttackConfig
from advslam.core.paths import shared_dir
from advslam.core.provenance import atomic_write_text, git_sha
from advslam.report.build import markdown_table
from advslam.study.notebook import RANDOM_SURROGATE, run_grid

NOISE_SEEDS = (0, 1, 2)
COLUMNS = ("ate_mean_origin_m", "ate_rmse_se3_m", "untracked_pct", "median_inliers", "attacked_frac",
           "mean_linf", "mean_psnr_db")


def grid(surrogate: str, detector: str) -> list[tuple[str, AttackConfig]]:
    """(row, config) pairs: every FGSM row is followed by its random-sign control under the same schedule and
    modality (three seeds sharing one row)."""
    g: list[tuple[str, AttackConfig]] = [("baseline", AttackConfig())]

    def attack(name: str, **kw) -> None:
        g.append((f"fgsm {name}", AttackConfig(method="fgsm", surrogate=surrogate, **kw)))
        g.extend((f"noise {name}", AttackConfig(method="noise", seed=s, **kw)) for s in NOISE_SEEDS)

    for eps in STUDY_EPS:
        attack(f"all eps={eps:g}", eps=eps)
    for eps in (0.10, 0.30):  # the random-weights control: same architecture, no ImageNet knowledge
        g.append((f"fgsm random-weights eps={eps:g}",
                  AttackConfig(method="fgsm", surrogate=RANDOM_SURROGATE, eps=eps)))
    for rate in ("1/2", "1/3"):
        attack(f"rate {rate} eps=0.1", eps=0.10, schedule="rate", rate=rate)
    attack("time eps=0.1", eps=0.10, schedule="time")
    attack("spatial eps=0.1", eps=0.10, schedule="spatial", detector=detector)
    for mod in ("depth", "rgbd"):
        attack(f"{mod} eps=0.05", eps=0.05, modality=mod)
    return g


def main(argv: list[str] | None = None) -> int:
    root = shared_dir()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dir", nargs="?",
                    default=str(root / "data/tum/rgbd_dataset_freiburg1_xyz_head150") if root else None)
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--out", default="reports/runs", help="runs directory (the notebooks' default, so that "
                    "`advslam batch params/offline.yaml` reuses these runs)")
    ap.add_argument("--max-frames", type=int, default=150, help="frames per run (offline.yaml's length)")
    ap.add_argument("--table", default="reports/attack_grid.md", help="also write the Markdown table here")
    args = ap.parse_args(argv)
    if args.seq_dir is None:
        ap.error("no sequence given and ADVSLAM_SHARED is not set")
    det = f"darknet:{root / 'models/detect/yolo-fastest-1.1-xl.cfg'}:{root / 'models/detect/yolo-fastest-1.1-xl.weights'}"
    rows = []
    for name, att in grid(default_surrogate(), det):
        r = run_grid(args.seq_dir, {name: att}, args.out, features=args.features, max_frames=args.max_frames)
        r = r.iloc[0]
        rows.append(r)
        print(f"{name:30s} ate_mean_origin={r.ate_mean_origin_m:.4f} rmse={r.ate_rmse_se3_m:.4f} "
              f"untracked={r.untracked_pct:.1f}% inliers={r.median_inliers:.0f}", file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    # Seeds of the same row collapse into mean and spread (std over seeds; 0 for single runs).
    agg = df.groupby("run", sort=False).agg({k: ["mean", "std", "count"] for k in COLUMNS})
    table = pd.DataFrame({"n_seeds": agg[("ate_mean_origin_m", "count")]})
    for k in COLUMNS:
        table[k] = agg[(k, "mean")]
        if k.startswith("ate") or k == "untracked_pct":
            table[k + "_std"] = agg[(k, "std")].fillna(0.0)
    md = markdown_table(table)
    print(md)
    if args.table:
        atomic_write_text(args.table, f"# Attacked runs on {Path(args.seq_dir).name} ({args.features})\n\n"
                          f"`python benchmarks/attack_grid.py` at git {git_sha()}; std over the three noise "
                          "seeds (0 for single runs).\n\n" + md)
    print(json.dumps(table.reset_index().to_dict(orient="records")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
