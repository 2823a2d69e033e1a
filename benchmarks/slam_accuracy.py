"""Accuracy and tracking honesty of the SLAM back ends: front ends x profiles x sequences (x RANSAC seeds).

    python benchmarks/slam_accuracy.py [SEQ_DIR ...] [--features xfeat,orb] [--profiles full,orbslam2,vo]
                                       [--seed 0 [--seed 1 ...]] [--synth-frames 150] [--set KEY=VALUE ...]
                                       [--ablation] [--revisit]

Default sequences: the shared fr1_xyz head (150 frames) and fr1_rpy head (200 frames) under
``$ADVSLAM_SHARED/data/tum/``, and the synthetic sequence (``advslam.data.synth``, seed 0, rendered into the
cache on first use). Each run is the deterministic default mode through :func:`advslam.slam.run.run_slam`,
so the numbers are those a ``metrics.json`` holds. Prints one line per run and, as its LAST line, one JSON
object ``{sequence: {front_end: {profile: {ate_rmse_se3_m, untracked_pct, false_tracked_pct, fps}}}}``;
each run also gives ``n_keyframes``, ``n_culled_keyframes`` and ``n_loop_corrections``; with several ``--seed``,
each value is the list over seeds plus ``ate_mean`` / ``ate_spread_pct`` (max - min over the mean), the
robustness goal of issue 10. ``--set`` overrides a :class:`SlamConfig` field for every run
(an ablation: ``--set cull_keyframes=false``); values are read as JSON, else taken as strings.
``--ablation`` runs the ladder of :data:`advslam.slam.profiles.ABLATION` instead of ``--profiles`` (odometry
only, PnP only, PnP + odometry, + BA, + local map, + loop closure = ``full``); the JSON's third level is then
the step. ``--revisit`` plays each sequence forward and then backward (re-stamped at its median frame
interval, the groundtruth with it), so that every place is seen twice: a probe of map reuse, loop closure and
relocalisation on real frames, which the short heads otherwise do not show (the judged full sequences
revisit their scenes for 700-800 frames). Its sequences are named ``<name>_revisit``. Played backward, a
rolling shutter reads its rows bottom to top, which no camera of the sequence does, so the revisit runs with
``rolling_shutter=false`` (the compensation is measured on the forward sequences; ``--set rolling_shutter=true``
runs it anyway).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

METRICS = ("ate_rmse_se3_m", "untracked_pct", "false_tracked_pct", "fps")
HEADS = ("rgbd_dataset_freiburg1_xyz_head150", "rgbd_dataset_freiburg1_rpy_head200")


def _sequences(args, ap) -> list[Path]:
    if args.seq_dirs:
        return [Path(p) for p in args.seq_dirs]
    from advslam.data.synth import ensure_synthetic
    from advslam.core.paths import shared_dir

    root = shared_dir()
    if root is None:
        ap.error("no SEQ_DIR given and ADVSLAM_SHARED is not set")
    return [root / "data/tum" / h for h in HEADS] + [ensure_synthetic(frames=args.synth_frames, seed=0)]


def replay(frames: list, order: list[int], gt_path: Path) -> list:
    """``frames`` in ``order``, re-stamped at their median frame interval from the first timestamp, with a
    groundtruth file for them at ``gt_path`` (frames without groundtruth have none there either)."""
    from advslam.eval.metrics import write_tum

    ts = np.array([f.timestamp for f in frames])
    dt = float(np.median(np.diff(ts))) if len(ts) > 1 else 1 / 30
    out = [frames[i].replace(index=k, timestamp=ts[0] + k * dt) for k, i in enumerate(order)]
    have = [f for f in out if f.pose is not None]
    write_tum(gt_path, np.array([f.timestamp for f in have]), [f.pose for f in have])
    return out


def revisit(frames: list, gt_dir: Path, name: str) -> tuple[list, Path]:
    """``frames`` then the same frames backwards (the last not twice), :func:`replay`-ed, and the path of their
    groundtruth in ``gt_dir``."""
    gt_path = gt_dir / f"{name}_revisit_groundtruth.txt"
    order = list(range(len(frames))) + list(range(len(frames) - 2, -1, -1))
    return replay(frames, order, gt_path), gt_path


def _overrides(pairs: list[str], ap) -> dict:
    import dataclasses

    from advslam.slam.config import SlamConfig

    fields = {f.name for f in dataclasses.fields(SlamConfig)} - {"features", "profile", "seed"}  # own flags
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in fields:
            ap.error(f"--set {pair!r}: expected KEY=VALUE with KEY a SlamConfig field ({', '.join(sorted(fields))})")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main(argv: list[str] | None = None) -> int:
    from advslam.data.tum import TumSequence
    from advslam.slam.profiles import ABLATION, PROFILES
    from advslam.slam.run import run_slam
    from advslam.slam.config import SlamConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dirs", nargs="*")
    ap.add_argument("--features", default="xfeat,orb")
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--seed", type=int, action="append", default=None, help="RANSAC seed (repeat for several)")
    ap.add_argument("--synth-frames", type=int, default=150)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a SlamConfig field")
    ap.add_argument("--ablation", action="store_true", help="run the ablation ladder instead of --profiles")
    ap.add_argument("--revisit", action="store_true", help="play each sequence forward, then backward")
    args = ap.parse_args(argv)
    overrides = _overrides(args.set, ap)
    if args.revisit:
        overrides.setdefault("rolling_shutter", False)
    # (label, profile, switches): a profile's own defaults, or an ablation step's switches over ``full``.
    variants = ([(step, "full", sw) for step, sw in ABLATION.items()] if args.ablation
                else [(prof, prof, {}) for prof in args.profiles.split(",")])
    logging.basicConfig(level=logging.WARNING)
    seeds = args.seed or [0]
    out: dict = {}
    gt_dir = Path(tempfile.mkdtemp(prefix="slam_accuracy_"))  # the revisits' groundtruth
    try:
        for seq_dir in _sequences(args, ap):
            seq = TumSequence(seq_dir)
            frames = list(seq)
            name = seq_dir.name
            gt_path = seq.groundtruth_path
            if args.revisit:
                frames, gt_path = revisit(frames, gt_dir, name)
                name += "_revisit"
            for fe in args.features.split(","):
                for label, prof, switches in variants:
                    runs = []
                    for seed in seeds:
                        cfg = SlamConfig(features=fe, profile=prof, seed=seed, **{**switches, **overrides})
                        res = run_slam(frames, seq.camera, cfg, gt_path=gt_path, progress=False,
                                       prefetch=True)
                        m = {k: float(res.metrics[k]) for k in METRICS}
                        m.update(n_keyframes=res.n_keyframes, n_culled_keyframes=res.n_culled_keyframes,
                                 n_loop_corrections=res.n_loop_corrections)
                        runs.append(m)
                        print(f"{name} {fe} {label} seed={seed}: " + " ".join(f"{k}={v:.4f}" for k, v in m.items()),
                              file=sys.stderr, flush=True)
                    if len(runs) == 1:
                        entry = runs[0]
                    else:
                        entry = {k: [r[k] for r in runs] for k in runs[0]}
                        ate = np.array(entry["ate_rmse_se3_m"])
                        entry.update(ate_mean=float(ate.mean()), ate_spread_pct=float(100 * np.ptp(ate) / ate.mean()))
                    out.setdefault(name, {}).setdefault(fe, {})[label] = entry
    finally:
        shutil.rmtree(gt_dir, ignore_errors=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
