"""Frames per second of the whole SLAM pipeline (features, matching, PnP, odometry, BA) per front end.

    python benchmarks/slam_fps.py [SEQ_DIR] [--frames N] [--features orb,xfeat,aliked,disk] [--profile full]

Default sequence: the shared fr1_xyz head (640x480). Models are loaded and warmed up before timing; the time
is the sum of the per-frame ``t_total`` (what ``Slam.process`` spends) plus the wait for the last
bundle adjustment, which by default runs in a worker process beside tracking (``--ba-inline``: in line).
The front end runs a frame ahead of the tracker, in a thread (``advslam.slam.system.lookahead``, as
``advslam slam`` runs; ``--no-prefetch``: in line), so a frame's time is the wait for its features plus the
tracking, and the "features" stage printed is the front end's own time beside it.
It times the live mode (``SlamConfig(deterministic=False)``: Open3D's odometry on every core, runs differ by
thread timing); ``--deterministic`` times the study's bit-reproducible default. Prints a per-stage profile per
front end, and as its LAST line one JSON object ``{"orb": fps, "xfeat": fps, "aliked": fps, "disk": fps}``.
Before and after each front end it times a fixed one-thread workload (:func:`reference_ms`): on a shared
host the same code ran at half speed within an hour (orb 12 and 25 fps, every stage twice as slow), so an
fps means little without the machine's speed beside it.
The slow front ends (aliked, disk: ~0.7 s and ~3 s per frame for the CNN alone on 2 cores) run on fewer frames
(``--slow-frames``) so the benchmark finishes in minutes; fps is a per-frame rate either way.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np

STAGES = ("t_features", "t_matching", "t_pnp", "t_odometry", "t_ba")


def reference_ms(repeats: int = 15) -> float:
    """Median milliseconds of a fixed one-thread workload (numpy's sort of 2**20 floats): the machine's speed
    at the time of the run, to read an fps against (it doubles when a shared host is busy)."""
    a = np.random.default_rng(0).random(2 ** 20)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        np.sort(a)
        times.append(time.perf_counter() - t)
    return 1000 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    from advslam.data.tum import TumSequence
    from advslam.core.paths import shared_dir
    from advslam.slam.config import SlamConfig
    from advslam.slam.system import Slam, lookahead

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dir", nargs="?", default=None)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--slow-frames", type=int, default=30, help="frames for aliked and disk")
    ap.add_argument("--features", default="orb,xfeat,aliked,disk")
    ap.add_argument("--deterministic", action="store_true",
                    help="the study's bit-reproducible mode (SlamConfig's default: odometry on one thread); "
                         "without it the benchmark runs the live mode, as on a robot (deterministic=False)")
    ap.add_argument("--profile", default="full", help="SLAM profile (advslam.slam.profiles; default %(default)s)")
    ap.add_argument("--ba-inline", action="store_true",
                    help="run bundle adjustment in the tracking thread (SlamConfig.ba_background=False)")
    ap.add_argument("--no-prefetch", action="store_true",
                    help="extract each frame's features in line, not one frame ahead beside tracking "
                         "(advslam.slam.system.lookahead; the same records either way)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seq_dir = args.seq_dir
    if seq_dir is None:
        root = shared_dir()
        if root is None:
            ap.error("no SEQ_DIR given and ADVSLAM_SHARED is not set")
        seq_dir = root / "data/tum/rgbd_dataset_freiburg1_xyz_head150"
    out = {}
    for name in args.features.split(","):
        n = args.frames if name in ("orb", "xfeat") else args.slow_frames
        seq = TumSequence(seq_dir, max_frames=n)
        frames = list(seq)  # decode PNGs before timing: the benchmark measures the pipeline, not the disk
        config = SlamConfig(features=name, profile=args.profile, ba_background=not args.ba_inline,
                            deterministic=args.deterministic)
        warm = Slam(seq.camera, config)
        for f in frames[:3]:
            warm.process(f)
        from advslam.slam.ba import worker

        # Start the worker processes before timing, as the model is loaded before timing.
        if config.use_ba and config.ba_background:
            worker("ba")
        if config.use_loop_closure and config.loop_background:
            worker("loop")
        ref_before = reference_ms()
        slam = Slam(seq.camera, config)
        slam.extractor = warm.extractor  # the warmed-up model
        source = ((f, None) for f in frames) if args.no_prefetch else lookahead(slam, frames)
        recs = [slam.process(f, extracted) for f, extracted in source]
        t = time.perf_counter()
        slam.finish()  # the last BA still in flight counts too
        total = sum(r.t_total for r in recs) + time.perf_counter() - t
        out[name] = round(len(recs) / total, 2)
        ref_after = reference_ms()
        prof = {k[2:]: 1000 * float(np.mean([getattr(r, k) for r in recs])) for k in STAGES}
        # Prefetched, the front end's time runs beside the tracker's and is not part of the frame's.
        tracking = sum(v for k, v in prof.items() if args.no_prefetch or k != "features")
        other = 1000 * total / len(recs) - tracking
        tracked = sum(r.tracked for r in recs)
        mode = ("deterministic" if args.deterministic else "live") + f", {args.profile}" + \
            (", features in line" if args.no_prefetch else ", features a frame ahead")
        print(f"{name} ({mode}): {out[name]:.2f} fps over {len(recs)} frames ({tracked} tracked, "
              f"{len(slam.map)} keyframes); "
              "ms/frame " + " ".join(f"{k}={v:.1f}" for k, v in prof.items()) + f" other={other:.1f}; "
              f"machine reference {ref_before:.1f} ms before, {ref_after:.1f} after", flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
