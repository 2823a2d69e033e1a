"""Benchmark: issue 11's white-box goal. At eps 0.03 with 10 PGD steps on real frames, does the front end's own
network, attacked with the matching loss, bring median PnP inliers to <= 10 % of the luma-matched noise
control's (and how many frames does it make LOST)? And how close do transfer attacks get?

A thin CLI over :func:`advslam.study.whitebox.compare` / :func:`advslam.study.whitebox.summarize`: on the first ``--frames``
frames from ``--start`` of a TUM sequence (default: the shared fr1_xyz head), for every seed of ``--seeds`` (the
attack's and the RANSAC seed), the clean run, the white box (PGD with random start on ``feature:FE:match``), the
transfer rungs named by ``--ladder`` (default none; ``all`` for :data:`advslam.study.whitebox.LADDER`) and both noise
controls. Perturbations go through the bank (``ADVSLAM_CACHE``) and runs are kept under ``--out``, so a rerun
only reads back. The last output line is one JSON object ``{"control": {...}, "attacks": {name: {median_inliers,
ratio_to_control, ci95, lost_pct, goal_met}}, ...}``.
Usage: ``python benchmarks/whitebox.py [SEQ_DIR] [--frames 40] [--start 0] [--steps 10] [--eps 0.03]
[--seeds 0 1 2 3 4] [--features xfeat] [--profile orbslam2] [--ladder all | NAME ...] [--out DIR]``. The match
loss' weights were chosen on frame pairs 0-1 and 20-21: ``--start 100`` measures it on frames it was not tuned on.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile

from advslam.study import whitebox
from advslam.study.notebook import records, resolve_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", nargs="?", default="fr1_xyz_head150",
                    help="TUM sequence directory or name (default: the shared fr1_xyz head)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--start", type=int, default=0, help="first frame (e.g. 100: frames the loss was not tuned on)")
    ap.add_argument("--eps", type=float, default=0.03)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="attack and RANSAC seeds")
    ap.add_argument("--features", default="xfeat", help="SLAM front end (the white box attacks its network)")
    ap.add_argument("--profile", default="orbslam2", help="SLAM profile")
    ap.add_argument("--ladder", nargs="*", default=[],
                    help=f"transfer rungs: all, or any of {', '.join(repr(n) for n in whitebox.LADDER_NAMES)}")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    seq = resolve_sequence(args.seq)
    ladder = None if args.ladder == ["all"] else args.ladder

    with tempfile.TemporaryDirectory() as tmp:
        df = whitebox.compare(seq, eps=args.eps, steps=args.steps, frames=args.frames, start=args.start,
                              seeds=args.seeds, front_end=args.features, profile=args.profile, ladder=ladder,
                              runs_dir=args.out or tmp)
    summary = whitebox.summarize(df)
    out = {}
    for r in records(summary):
        out[r["attack"]] = {"kind": r["kind"], "median_inliers": r["median_inliers_mean"],
                            "ratio_to_control": r["ratio_mean"], "ci95": [r["ratio_ci_low"], r["ratio_ci_high"]],
                            "lost_pct": r["lost_pct_mean"], "goal_met": r["goal_met"]}
        print(f"{r['attack']:22s} median inliers {r['median_inliers_mean']:6.1f}  "
              f"= {100 * r['ratio_mean']:5.1f} % of the control  LOST {r['lost_pct_mean']:5.1f} %", flush=True)
    control = out.pop(whitebox.CONTROL)
    print(json.dumps({"sequence": seq.name, "start": args.start, "frames": args.frames, "eps": args.eps,
                      "steps": args.steps, "seeds": args.seeds, "features": args.features,
                      "profile": args.profile, "goal_ratio": whitebox.GOAL_RATIO, "control": control,
                      "attacks": out}))


if __name__ == "__main__":
    main()
