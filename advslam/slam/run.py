"""Recording a SLAM run: the tracker's records -> ``frames.csv``, ``trajectory.txt``, ``metrics.json``.

:func:`advslam.slam.system.track` only tracks; this module streams each record to ``frames.csv`` as it
arrives (a crash keeps the log so far), evaluates the trajectory against groundtruth with evo, and writes the
trajectory and the metrics. The plain run (:func:`run_slam`, ``advslam slam``) and the attacked run
(:mod:`advslam.study.experiment`) both record through here.

ORB-SLAM2: ``System::SaveTrajectoryTUM``. Departs: every input frame gets a row (LOST ones included, holding the
last tracked pose for the study's ATE) and the run is evaluated with evo here.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from advslam.data.camera import Camera
from advslam.data.tum import Frame
from advslam.slam.config import SlamConfig
from advslam.slam.records import FrameRecord, SlamResult
from advslam.slam.system import track

#: The outputs of a SLAM run directory.
SLAM_OUTPUTS = ("frames.csv", "trajectory.txt", "metrics.json")
CSV_COLUMNS = ["index", "timestamp", "state", "tx", "ty", "tz", "qx", "qy", "qz", "qw", "n_keypoints",
               "n_matches", "n_inliers", "n_motion_inliers", "n_ref_inliers", "rmse_px", "motion_dt", "motion_dr",
               "t_features", "t_matching", "t_pnp", "t_odometry", "t_ba", "t_total",
               "work", "frames_since_lost", "keyframe", "ref_keyframe", "relocalized", "pose_source",
               "odom_fitness", "valid_depth_pct", "reason"]


def record_row(rec: FrameRecord) -> dict:
    from scipy.spatial.transform import Rotation

    row = {k: getattr(rec, k) for k in CSV_COLUMNS if hasattr(rec, k)}
    if rec.pose is not None:
        t = rec.pose[:3, 3]
        q = Rotation.from_matrix(rec.pose[:3, :3]).as_quat()
        row.update(tx=f"{t[0]:.6f}", ty=f"{t[1]:.6f}", tz=f"{t[2]:.6f}", qx=f"{q[0]:.6f}", qy=f"{q[1]:.6f}",
                   qz=f"{q[2]:.6f}", qw=f"{q[3]:.6f}")
    else:
        row.update({k: "" for k in ("tx", "ty", "tz", "qx", "qy", "qz", "qw")})
    row["timestamp"] = f"{rec.timestamp:.6f}"
    for k in ("t_features", "t_matching", "t_pnp", "t_odometry", "t_ba", "t_total"):
        row[k] = f"{getattr(rec, k):.5f}"
    row["odom_fitness"] = f"{rec.odom_fitness:.4f}"
    row["rmse_px"] = f"{rec.rmse_px:.3f}"
    row["motion_dt"] = f"{rec.motion_dt:.4f}"
    row["motion_dr"] = f"{rec.motion_dr:.3f}"
    row["valid_depth_pct"] = f"{rec.valid_depth_pct:.1f}"
    row["keyframe"] = int(rec.keyframe)
    row["relocalized"] = int(rec.relocalized)
    return row


class FrameLog:
    """Streams ``frames.csv``, one row per record, flushed as it is written (a crash keeps the log so far)."""

    def __init__(self, path: str | Path):
        self._fh = open(path, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=CSV_COLUMNS)
        self._writer.writeheader()

    def write(self, rec: FrameRecord) -> None:
        self._writer.writerow(record_row(rec))
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> "FrameLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def timing_summary(records: list[FrameRecord]) -> dict:
    keys = ("t_features", "t_matching", "t_pnp", "t_odometry", "t_ba", "t_total")
    return {f"mean_{k}": float(np.mean([getattr(r, k) for r in records])) for k in keys}


def slam_metrics(result: SlamResult, config: SlamConfig, gt_path: str | Path | None = None,
                 sequence_root: str | Path | None = None) -> dict:
    """The run's ``metrics.json``: trajectory metrics through evo (when there is groundtruth), throughput,
    per-stage timing, the configuration and provenance."""
    from advslam.core.provenance import provenance, sequence_checksum, sha256_file

    metrics: dict = {}
    if gt_path is not None:
        from evo.core.trajectory import PoseTrajectory3D

        from advslam.eval.metrics import evaluate_trajectories, read_tum

        est = PoseTrajectory3D(poses_se3=list(result.poses), timestamps=result.timestamps)
        metrics.update(evaluate_trajectories(read_tum(gt_path), est, result.tracked, degenerate_ok=True))
    metrics.update(fps=result.fps, n_keyframes=result.n_keyframes, n_frames_input=len(result.records),
                   features=config.features, profile=config.profile, mode=config.mode, config=config.to_dict(),
                   n_relocalizations=int(sum(r.relocalized for r in result.records)),
                   n_loop_corrections=result.n_loop_corrections, n_culled_keyframes=result.n_culled_keyframes,
                   **timing_summary(result.records))
    data = {}
    if sequence_root is not None:
        data["sequence"] = sequence_checksum(sequence_root)
    if gt_path is not None:
        data["groundtruth"] = sha256_file(gt_path)
    metrics["provenance"] = provenance(params=config.to_dict(), data=data)
    return metrics


def write_outputs(out_dir: str | Path, result: SlamResult, metrics: dict) -> None:
    """``trajectory.txt`` (TUM format, one pose per input frame) and ``metrics.json``, each atomically."""
    from advslam.eval.metrics import write_tum
    from advslam.core.provenance import atomic_write_json

    out = Path(out_dir)
    tmp = out / ".trajectory.txt.tmp"
    write_tum(tmp, result.timestamps, list(result.poses))
    os.replace(tmp, out / "trajectory.txt")
    atomic_write_json(out / "metrics.json", metrics)


def _with_progress(frames, config: SlamConfig, hooks: list):
    from tqdm import tqdm

    bar = tqdm(frames, total=len(frames) if hasattr(frames, "__len__") else None, unit="frame",
               desc=f"slam[{config.features}]")
    keyframes = [0]

    def show(index: int, rec: FrameRecord) -> None:
        keyframes[0] += rec.keyframe
        bar.set_postfix(state=rec.state[0], kf=keyframes[0], inl=rec.n_inliers, refresh=False)

    hooks.append(show)
    return bar


def run_slam(frames: Sequence[Frame] | Iterable[Frame], camera: Camera, config: SlamConfig | None = None,
             out_dir: str | Path | None = None, gt_path: str | Path | None = None, progress: bool = True,
             on_record: Callable[[int, FrameRecord], None] | None = None, prefetch: bool = False,
             share_features: bool = False) -> SlamResult:
    """Track ``frames`` and record the run: ``result.metrics`` always; with ``out_dir`` (an existing
    directory, written in place: callers stage it, see :mod:`advslam.core.rundir`) also ``frames.csv``,
    ``trajectory.txt`` and ``metrics.json``. ``gt_path`` defaults to the sequence's groundtruth when
    ``frames`` is a TumSequence; ``on_record``, ``prefetch`` and ``share_features`` as in
    :func:`~advslam.slam.system.track`."""
    config = config or SlamConfig()
    root = getattr(frames, "root", None)
    if gt_path is None and getattr(frames, "groundtruth_path", None) is not None and frames.groundtruth_path.is_file():
        gt_path = frames.groundtruth_path
    hooks: list[Callable[[int, FrameRecord], None]] = [on_record] if on_record is not None else []
    log = FrameLog(Path(out_dir) / "frames.csv") if out_dir is not None else None
    if log is not None:
        hooks.append(lambda index, rec: log.write(rec))
    source = _with_progress(frames, config, hooks) if progress else frames

    def observe(index: int, rec: FrameRecord) -> None:
        for hook in hooks:
            hook(index, rec)

    try:
        result = track(source, camera, config, on_record=observe, prefetch=prefetch, share_features=share_features)
    finally:
        if log is not None:
            log.close()
        if progress:
            source.close()
    result.metrics = slam_metrics(result, config, gt_path, root)
    if out_dir is not None:
        write_outputs(out_dir, result, result.metrics)
    return result
