"""Benchmark: issue 11's break points. Per (SLAM profile, front end, attack): eps*, the smallest eps at which
>= 5 % of the frames are LOST (bisection in log eps, :mod:`advslam.study.breakpoints`), the same for the luma-matched
noise control, the advantage eps*_noise / eps*_attack with a bootstrap 95 % CI over seeds, the margin left where
no eps <= 0.30 breaks tracking, and the inlier margin curve (median and 5th-percentile PnP inliers vs eps).

Attacks (``--attacks``, any of):

- ``whitebox``: PGD on the front end's own network with the matching loss (``feature:FRONT_END:match``),
  ``--steps`` steps, random start seeded by the seed; only for learned front ends (xfeat, aliked, disk);
- ``transfer``: FGSM on the TFLite MobileNetV2 (``--transfer`` to change it); the bank keeps sign(grad) once
  per frame and every eps of the bisection derives from it, so only the first search pays for gradients;
- ``noise``: the control, ``--method noise --channels shared`` (luma-matched), seeded by the seed.

Each seed s runs the clean frames, the noise search and each attack's search with SLAM seed s (the RANSAC seed),
so an attack and its control are paired by seed. Perturbations go through the bank (``ADVSLAM_CACHE``):
searches of different profiles visit the same log-eps grid points and reuse each other's PGD perturbations.

Cost and defaults (sized for <= 30 min on 2 cores). A search tries eps = 0.30 and then ``ceil(log2(1 / tol_u))``
midpoints, tol_u = log(1 + rel_tol) / log(0.30 / (1/255)): 4 at the default rel_tol 0.35 (the grid's eps* is
within 31 % of the true one), 5 runs per search. PGD on xfeat costs ~2.6 s per frame per eps (10 steps), SLAM
~0.2 s per frame, FGSM one gradient per frame in all; the vo searches mostly visit grid points orbslam2 has
already run, so their PGD comes from the bank. Time scales with frames x seeds: 20 frames x 2 seeds took 671 s
on this 2-core machine, so the defaults, 20 frames (5 % LOST = 1 frame) x 5 seeds (the issue's minimum for a
CI), take ~28 min. The batch's ``10_breakpoints`` job (params/offline.yaml) runs exactly these defaults through
the same :func:`advslam.study.breakpoints.break_point_table`; its minutes are in reports/README.md (section Batch).

Usage: ``python benchmarks/breakpoints.py [SEQ_DIR] [--frames 20] [--seeds 5] [--profiles orbslam2 vo]
[--features xfeat] [--attacks whitebox,transfer,noise] [--rel-tol 0.35] [--steps 10] [--out DIR]``. Progress goes
to stderr; the last stdout line is one JSON object ``{profile: {front_end: {attack: {eps_star, eps_star_noise,
advantage, ci95, margin, curve, ...}}}}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time

from advslam.study.breakpoints import ATTACKS, EPS_MAX, LOST_FRACTION, TRANSFER, break_point_table
from advslam.study.notebook import resolve_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", nargs="?", default="fr1_rpy_head200",
                    help="TUM sequence directory or name (default: the shared fr1_rpy head)")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..K-1 (noise, PGD start, RANSAC)")
    ap.add_argument("--profiles", nargs="+", default=["orbslam2", "vo"])
    ap.add_argument("--features", nargs="+", default=["xfeat"], help="front ends")
    ap.add_argument("--attacks", default=",".join(ATTACKS), help=f"comma-separated, of {', '.join(ATTACKS)}")
    ap.add_argument("--transfer", default=TRANSFER, help="the transfer attack as METHOD:SURROGATE")
    ap.add_argument("--steps", type=int, default=10, help="PGD steps of the white box")
    ap.add_argument("--rel-tol", type=float, default=0.35, help="eps* to within this relative tolerance")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    seq = resolve_sequence(args.seq)
    t_start = time.perf_counter()

    def log(line: str) -> None:
        print(f"{line}  ({time.perf_counter() - t_start:.0f} s in all)", file=sys.stderr, flush=True)

    seeds = list(range(args.seeds))
    with tempfile.TemporaryDirectory() as tmp:
        table = break_point_table(seq, args.out or tmp, frames=args.frames, start=args.start, seeds=seeds,
                                  profiles=args.profiles, features=args.features,
                                  attacks=[a.strip() for a in args.attacks.split(",") if a.strip()],
                                  transfer=args.transfer, steps=args.steps, rel_tol=args.rel_tol, log=log)
    seconds = round(time.perf_counter() - t_start, 1)
    meta = {"sequence": seq.name, "start": args.start, "frames": args.frames, "seeds": seeds,
            "lost_fraction": LOST_FRACTION, "eps_max": EPS_MAX, "rel_tol": args.rel_tol, "steps": args.steps,
            "transfer": args.transfer, "seconds": seconds}
    print(f"done: {json.dumps(meta)}", file=sys.stderr)
    print(json.dumps(table))


if __name__ == "__main__":
    main()
