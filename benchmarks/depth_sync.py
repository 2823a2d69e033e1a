"""Does the Kinect's RGB-depth time offset limit the SLAM's accuracy? An oracle answers it.

    python benchmarks/depth_sync.py [SEQ_DIR] [--features xfeat] [--seed 0] [--modes recorded,rotation,motion]

TUM pairs each colour image with the depth image nearest in time (``advslam.data.tum``, within 20 ms); on
fr1 the two streams are not triggered together (on the fr1_rpy head the offset is 5.5 ms on average and up to
13.6 ms, at up to 180 deg/s), so a frame's depth is seen from a slightly different pose than its colour. The
oracle re-expresses every depth image at its colour image's timestamp with the *groundtruth* motion between
the two timestamps (``rotation``: its rotation only; ``motion``: rotation and translation), then runs SLAM
through :func:`advslam.slam.run.run_slam`. No deployed system knows that motion: if the oracle does not
lower the ATE, compensating the offset with an estimated motion will not either. The warp ignores lens
distortion (under 1 deg of motion its effect is far below a pixel). Default sequence: the shared fr1_rpy head.
Prints one line per mode and, as its LAST line, one JSON object ``{mode: {ate_rmse_se3_m, untracked_pct,
false_tracked_pct, offset_ms_mean, offset_ms_max}}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import numpy as np

MODES = ("recorded", "rotation", "motion")
METRICS = ("ate_rmse_se3_m", "untracked_pct", "false_tracked_pct")


def warp_depth(depth: np.ndarray, K: np.ndarray, T_cd: np.ndarray) -> np.ndarray:
    """``depth`` (metres) seen from the depth pose, re-rendered in a camera at ``T_cd`` (depth -> colour) of the
    same intrinsics: Open3D's back-projection and z-buffered projection. Where the view is magnified, a few
    pixels receive no point and are left without depth (as the Kinect leaves some): 10 % at a 5 % zoom,
    under 1 % (0.2 % mean) for the motion over an RGB-depth offset on the fr1_rpy head."""
    import open3d as o3d

    h, w = depth.shape
    intr = o3d.core.Tensor(K, o3d.core.float64)
    img = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth, np.float32)))
    cloud = o3d.t.geometry.PointCloud.create_from_depth_image(img, intr, depth_scale=1.0, depth_max=1e3)
    out = cloud.project_to_depth_image(w, h, intr, o3d.core.Tensor(T_cd, o3d.core.float64), depth_scale=1.0,
                                       depth_max=1e3)
    return np.asarray(out.as_tensor().numpy(), np.float32).reshape(h, w)


def oracle_sequence(ap: argparse.ArgumentParser, seq_dir):
    """The sequence a groundtruth oracle runs on: ``seq_dir``, or by default the shared fr1_rpy head; an
    argparse error when it cannot be found or has no groundtruth (an oracle needs the true motion)."""
    from advslam.data.tum import TumSequence
    from advslam.core.paths import shared_dir

    if seq_dir is None:
        root = shared_dir()
        if root is None:
            ap.error("no SEQ_DIR given and ADVSLAM_SHARED is not set")
        seq_dir = root / "data/tum/rgbd_dataset_freiburg1_rpy_head200"
    seq = TumSequence(seq_dir)
    if not seq.groundtruth_path.is_file():
        ap.error(f"{seq_dir}: no groundtruth.txt; the oracle needs the true motion")
    return seq


def main(argv: list[str] | None = None) -> int:
    from advslam.data.tum import _read_list, interpolate_poses, read_groundtruth
    from advslam.slam.config import SlamConfig
    from advslam.slam.run import run_slam

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dir", nargs="?", default=None)
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--profile", default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", default=",".join(MODES))
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    if unknown := sorted(set(modes) - set(MODES)):
        ap.error(f"--modes: unknown {unknown}; choose from {list(MODES)}")
    logging.basicConfig(level=logging.WARNING)
    seq = oracle_sequence(ap, args.seq_dir)
    frames = list(seq)
    # The depth images' own stamps, through the reader that checked depth.txt for the sequence.
    depth_ts = {(seq.root / name).resolve(): ts for _, ts, (name,) in _read_list(seq.root / "depth.txt", None)}
    gt_ts, gt = read_groundtruth(seq.groundtruth_path)
    t_rgb = np.array([f.timestamp for f in frames])
    t_depth = np.array([depth_ts[f.depth_path.resolve()] for f in frames])
    offsets = 1000 * np.abs(t_rgb - t_depth)
    poses_rgb = interpolate_poses(gt_ts, gt, t_rgb)
    poses_depth = interpolate_poses(gt_ts, gt, t_depth)
    out = {}
    for mode in modes:
        run_frames = frames
        if mode != "recorded":
            run_frames = []
            for f, Tc, Td in zip(frames, poses_rgb, poses_depth):
                if Tc is None or Td is None:  # no groundtruth around this frame: left as recorded
                    run_frames.append(f)
                    continue
                T_cd = np.linalg.inv(Tc) @ Td
                if mode == "rotation":
                    T_cd[:3, 3] = 0.0
                run_frames.append(f.replace(depth=warp_depth(f.depth, seq.camera.K, T_cd)))
        cfg = SlamConfig(features=args.features, profile=args.profile, seed=args.seed)
        res = run_slam(run_frames, seq.camera, cfg, gt_path=seq.groundtruth_path, progress=False, prefetch=True)
        m = {k: float(res.metrics[k]) for k in METRICS}
        m.update(offset_ms_mean=float(offsets.mean()), offset_ms_max=float(offsets.max()))
        out[mode] = m
        print(f"{seq.name} {args.features}/{args.profile} seed={args.seed} {mode}: "
              + " ".join(f"{k}={v:.4f}" for k, v in m.items()), file=sys.stderr, flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
