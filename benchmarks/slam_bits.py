"""Benchmark: the bits of every deterministic SLAM run, for a refactor that must move none (issue 27).

For each shared head x front end x profile, :func:`advslam.slam.system.track` in deterministic mode, hashed over
every pose of the trajectory and every record's state, inliers, matches, work count, keyframe flag, reference
keyframe, reason and relative pose: one 16-hex digest per run (with its keyframe, loop-correction, culled and
tracked counts beside it). Run it at the commit before a change and after, on the same machine (bits hold on one
numerics fingerprint only), and compare: ``--compare BEFORE.json`` exits 1 naming each run that differs.

Usage: ``python benchmarks/slam_bits.py [--features orb xfeat] [--profiles full orbslam2 vo]
[--heads fr1_xyz_head150 fr1_rpy_head200] [--out bits.json] [--compare before.json]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

from advslam.data.tum import TumSequence
from advslam.slam.config import SlamConfig
from advslam.slam.system import track
from advslam.study.notebook import resolve_sequence


def digest(result) -> str:
    """16 hex of a run's poses and records (timings left out: they are not bits of the run)."""
    h = hashlib.sha256(result.poses.tobytes())
    for r in result.records:
        h.update(f"{r.state}{r.n_inliers}{r.n_matches}{r.work}{r.keyframe}{r.ref_keyframe}{r.reason}".encode())
        if r.rel_pose is not None:
            h.update(r.rel_pose.tobytes())
    return h.hexdigest()[:16]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", nargs="+", default=["orb", "xfeat"])
    ap.add_argument("--profiles", nargs="+", default=["full", "orbslam2", "vo"])
    ap.add_argument("--heads", nargs="+", default=["fr1_xyz_head150", "fr1_rpy_head200"])
    ap.add_argument("--out", default=None, help="write the digests here (JSON)")
    ap.add_argument("--compare", default=None, help="digests of an earlier commit (JSON) to compare with")
    args = ap.parse_args()
    out = {}
    for head in args.heads:
        seq = TumSequence(resolve_sequence(head))
        for features in args.features:
            for profile in args.profiles:
                res = track(seq, seq.camera, SlamConfig(features=features, profile=profile))
                key = f"{head}/{features}/{profile}"
                out[key] = (f"{digest(res)} kf={res.n_keyframes} loops={res.n_loop_corrections} "
                            f"culled={res.n_culled_keyframes} tracked={int(res.tracked.sum())}")
                print(key, out[key], flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1, sort_keys=True)
    if args.compare:
        with open(args.compare) as fh:
            before = json.load(fh)
        moved = [k for k in out if k in before and before[k] != out[k]]
        for k in moved:
            print(f"MOVED {k}: {before[k]} -> {out[k]}")
        print(f"{len(out) - len(moved)} of {len(out)} runs bit-identical to {args.compare}")
        return 1 if moved else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
