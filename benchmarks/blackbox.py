"""Benchmark: the black-box attacks of notebook 13 on one window of real frames, outside the batch (issue 31 §3).

One of ``transfer`` (PGD on a source network's match loss judged by target front ends, :func:`blackbox.compare_transfer`),
``universal`` (deltas learned on another sequence, :func:`blackbox.compare_universal`) or ``query`` (Square Attack on
the SLAM's published output, :func:`blackbox.compare_query`), each beside the clean run and the luma-matched noise
control over the seeds; prints the summary table, the per-seed LOST %, the notebook's sentences and the wall time.
Runs go to ``--runs`` (a run cache: a rerun reads them back).

Usage: ``ADVSLAM_SHARED=../shared OMP_NUM_THREADS=1 python benchmarks/blackbox.py transfer --sources xfeat
--targets xfeat orb`` (defaults: fr1_rpy_head200 frames 100-129, orbslam2, eps 0.03, seeds 0-4).
"""

from __future__ import annotations

import argparse
import time

import pandas as pd


def main() -> None:
    from advslam.study import blackbox
    from advslam.study.notebook import resolve_sequence

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["transfer", "universal", "query"])
    ap.add_argument("--sequence", default="fr1_rpy_head200")
    ap.add_argument("--train", default="fr1_xyz_head150", help="universal: the sequence the deltas are learned on")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--start", type=int, default=100)
    ap.add_argument("--eps", type=float, default=0.03)
    ap.add_argument("--steps", type=int, default=10, help="transfer: PGD steps; universal: ascent steps (20)")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--sources", nargs="+", default=["xfeat"])
    ap.add_argument("--targets", nargs="+", default=["xfeat", "orb"])
    ap.add_argument("--profile", default="orbslam2")
    ap.add_argument("--runs", default="/tmp/advslam-blackbox-runs")
    args = ap.parse_args()
    pd.set_option("display.width", 250)
    seq = resolve_sequence(args.sequence)
    common = dict(eps=args.eps, frames=args.frames, start=args.start, seeds=args.seeds, profile=args.profile,
                  runs_dir=args.runs)
    t = time.perf_counter()
    if args.kind == "transfer":
        df = blackbox.compare_transfer(seq, sources=args.sources, targets=args.targets, steps=args.steps, **common)
    elif args.kind == "universal":
        df = blackbox.compare_universal(seq, resolve_sequence(args.train), sources=args.sources, targets=args.targets,
                                        steps=20 if args.steps == 10 else args.steps, batch=2, train_frames=10,
                                        train_stride=14, **common)
    else:
        df = blackbox.compare_query(seq, targets=args.targets, queries=args.queries, **common)
    s = blackbox.summarize(df)
    cols = ["target", "attack", "kind", "seeds", "lost_pct_mean", "lost_pct_ci_low", "lost_pct_ci_high",
            "median_inliers_mean", "ratio_mean", "ratio_ci_low", "ratio_ci_high", "verdict", "mde_inliers"]
    print(s[[c for c in cols if c in s]].to_string())
    print(df.pivot_table(index=["target", "attack"], columns="seed", values="lost_pct").round(1).to_string())
    for line in blackbox.sentences(s, f"{args.sequence} frames {args.start}-{args.start + args.frames - 1}, "
                                      f"{args.profile}, eps {args.eps:g}"):
        print("-", line)
    print(f"seconds {time.perf_counter() - t:.0f}")


if __name__ == "__main__":
    main()
