"""Does the Kinect's rolling shutter limit the SLAM's accuracy? A groundtruth oracle answers it.

    python benchmarks/rolling_shutter.py [SEQ_DIR] [--readout-ms 30,-30] [--features xfeat] [--seed 0]
                                         [--backward]

The Kinect's colour camera is a CMOS sensor with a rolling shutter: its rows are exposed one after another over
the readout time, so while the camera turns each row sees the scene from a slightly different orientation. At
fr1_rpy's 60-180 deg/s a readout of ~30 ms (the value Kerl et al., ICCV 2015, simulate for such RGB-D
cameras) turns the camera 2-5 deg between the first row and the last, which no single pose per frame can
explain. The oracle rectifies every frame to a global shutter at its timestamp with the *groundtruth*
angular velocity: row v is taken to be exposed ``(v - h/2) / h * readout`` after the timestamp, and each
pixel is moved along the rotation between the two times (colour bilinear, depth nearest, lens distortion
included; the translation over a few milliseconds is ignored, as it is mm). Then SLAM runs through
:func:`advslam.slam.run.run_slam` with the tracker's own compensation off. The readout time is not known for
these Kinects: a negative value reads the rows bottom to top. If no readout lowers the ATE, compensating the
shutter with an estimated velocity will not either. Beside the oracle's runs (``oracle <ms>``) come the
recorded frames as they are (``recorded``) and with the tracker's compensation at the camera's readout
(``tracker <ms>``, :mod:`advslam.slam.shutter`, the default). ``--backward`` plays the sequence time-reversed
(re-stamped at its median frame interval, the groundtruth with it): a reversed rolling-shutter video is one
read bottom to top, so the camera's readout is negated, and the tracker meets motion it was never run on.
Default sequence: the shared fr1_rpy head.
Prints one line per run and, as its LAST line, one JSON object ``{run: {ate_rmse_se3_m, untracked_pct,
false_tracked_pct}}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import numpy as np

METRICS = ("ate_rmse_se3_m", "untracked_pct", "false_tracked_pct")


def rectify_maps(K: np.ndarray, dist: np.ndarray, size: tuple[int, int], omega: np.ndarray,
                 readout_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps that take a rolling-shutter image to the global-shutter one at its mid-row time,
    for a camera turning at ``omega`` (rad/s, camera frame): the output pixel whose ray is ``r`` comes from
    the input pixel at ``exp(-dt [omega]x) r``, dt its row's exposure offset (first order in dt; solved for
    the input's own row with two fixed-point steps)."""
    import cv2

    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1)
    # undistortPoints' default 5 iterations leave 0.1 px at fr1's corners; iterate to convergence.
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rays = cv2.undistortPointsIter(pix.reshape(-1, 1, 2), K, dist, None, None, crit).reshape(-1, 2)
    rays = np.column_stack([rays, np.ones(len(rays))])
    src_v = pix[:, 1]
    for _ in range(2):
        dt = (src_v - h / 2) / h * readout_s
        src = rays - dt[:, None] * np.cross(omega, rays)
        uv, _ = cv2.projectPoints(src.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
        uv = uv.reshape(-1, 2)
        src_v = uv[:, 1]
    return uv[:, 0].reshape(h, w).astype(np.float32), uv[:, 1].reshape(h, w).astype(np.float32)


def angular_velocity(T_a: np.ndarray, T_b: np.ndarray, dt: float) -> np.ndarray:
    """Camera-frame angular velocity (rad/s) turning camera-to-world pose ``T_a`` into ``T_b`` in ``dt`` s."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).as_rotvec() / dt


def main(argv: list[str] | None = None) -> int:
    import cv2

    from depth_sync import oracle_sequence

    from advslam.data.tum import interpolate_poses, read_groundtruth
    from advslam.slam.config import SlamConfig
    from advslam.slam.run import run_slam

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq_dir", nargs="?", default=None)
    ap.add_argument("--readout-ms", default="30,-30", help="the oracle's readout times, ms")
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--profile", default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backward", action="store_true", help="play the sequence time-reversed (readout negated)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seq = oracle_sequence(ap, args.seq_dir)
    frames = list(seq)
    cam = seq.camera
    gt_path = seq.groundtruth_path
    tmp = None
    if args.backward:
        import dataclasses
        import tempfile
        from pathlib import Path

        from slam_accuracy import replay

        tmp = tempfile.TemporaryDirectory(prefix="rolling_shutter_")
        gt_path = Path(tmp.name) / "groundtruth.txt"
        frames = replay(frames, list(range(len(frames) - 1, -1, -1)), gt_path)
        cam = dataclasses.replace(cam, readout_s=-cam.readout_s)
    gt_ts, gt = read_groundtruth(gt_path)
    h_s = 0.01  # the angular velocity over +-10 ms of groundtruth (100 Hz)
    t = np.array([f.timestamp for f in frames])
    before, after = interpolate_poses(gt_ts, gt, t - h_s), interpolate_poses(gt_ts, gt, t + h_s)
    omegas = [None if a is None or b is None else angular_velocity(a, b, 2 * h_s) for a, b in zip(before, after)]
    rates = np.degrees([np.linalg.norm(o) for o in omegas if o is not None])
    out = {}
    runs = [("recorded", frames, False)]
    for readout_ms in (float(x) for x in args.readout_ms.split(",")):
        rectified = []
        for f, omega in zip(frames, omegas):
            if omega is None:  # no groundtruth around this frame: left as recorded
                rectified.append(f)
                continue
            mx, my = rectify_maps(cam.K, cam.dist_coeffs, (cam.width, cam.height), omega, readout_ms / 1000)
            # Replicated borders: a black wedge where the warp reaches outside would make edges to detect.
            rectified.append(f.replace(rgb=cv2.remap(f.rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                                       depth=cv2.remap(f.depth, mx, my, cv2.INTER_NEAREST)))
        runs.append((f"oracle {readout_ms:g} ms", rectified, False))
    if cam.readout_s:
        runs.append((f"tracker {1000 * cam.readout_s:g} ms", frames, True))
    for name, run_frames, compensate in runs:
        cfg = SlamConfig(features=args.features, profile=args.profile, seed=args.seed, rolling_shutter=compensate)
        res = run_slam(run_frames, cam, cfg, gt_path=gt_path, progress=False, prefetch=True)
        out[name] = m = {k: float(res.metrics[k]) for k in METRICS}
        label = seq.name + (" backward" if args.backward else "")
        print(f"{label} {args.features}/{args.profile} seed={args.seed} {name} "
              f"(turning {rates.mean():.0f} deg/s on average, {rates.max():.0f} at most): "
              + " ".join(f"{k}={v:.4f}" for k, v in m.items()), file=sys.stderr, flush=True)
    if tmp is not None:
        tmp.cleanup()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
