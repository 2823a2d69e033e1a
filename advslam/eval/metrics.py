"""Trajectory metrics, computed with evo exactly as ``evo_ape`` / ``evo_rpe`` compute them.

Keys (stable, used by the CLI, JSON outputs and reports):

- ``ate_mean_origin_m``: the study's metric, mean translational APE after aligning the first poses
  (``evo_ape tum GT EST --align_origin``), over all frames, untracked frames holding the last tracked pose;
- ``ate_rmse_se3_m``: TUM/evo standard, translational APE RMSE after SE(3) Umeyama alignment
  (``evo_ape tum GT EST --align``);
- ``rpe_trans_rmse_m``: translational RPE RMSE over a 1 s delta, expressed in frames from the median frame
  interval (``evo_rpe tum GT EST --delta N --delta_unit f``), since evo's deltas are frames or metres;
- ``untracked_pct``: percentage of frames the tracker reported LOST;
- ``n_frames``: frames evaluated (estimate poses associated to groundtruth).
"""

from __future__ import annotations

import copy
import csv
import logging
from pathlib import Path

import numpy as np
from evo.core import metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from advslam.errors import EvalError

logger = logging.getLogger(__name__)

#: evo's default association tolerance for TUM files (seconds).
MAX_DIFF = 0.01
KEYS = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "n_frames")


def read_tum(path: str | Path) -> PoseTrajectory3D:
    """A TUM-format trajectory through evo's reader, with a clear error for a bad file."""
    path = Path(path)
    if not path.is_file():
        raise EvalError(f"{path}: trajectory file not found")
    try:
        return file_interface.read_tum_trajectory_file(str(path))
    except Exception as exc:  # evo raises its own FileInterfaceException and numpy errors
        raise EvalError(f"{path}: not a TUM trajectory (timestamp tx ty tz qx qy qz qw per line): {exc}") from exc


def rpe_delta_frames(timestamps: np.ndarray, seconds: float = 1.0) -> int:
    """How many frames make ``seconds`` at the sequence's median frame rate (at least 1)."""
    if len(timestamps) < 2:
        return 1
    return max(1, int(round(seconds / float(np.median(np.diff(timestamps))))))


def evaluate_trajectories(traj_ref: PoseTrajectory3D, traj_est: PoseTrajectory3D,
                          tracked: np.ndarray | None = None, max_diff: float = MAX_DIFF) -> dict:
    """The metric dict for an estimate against a reference (both evo trajectories)."""
    if traj_est.num_poses < 2:
        raise EvalError(f"estimate has {traj_est.num_poses} poses; need at least 2 to evaluate")
    try:
        ref, est = sync.associate_trajectories(traj_ref, traj_est, max_diff=max_diff)
    except sync.SyncException as exc:
        raise EvalError(f"cannot associate estimate with groundtruth within {max_diff} s: {exc}") from exc
    if est.num_poses < 2:
        raise EvalError(f"only {est.num_poses} estimate poses match groundtruth timestamps within {max_diff} s")

    est_se3 = copy.deepcopy(est)
    est_se3.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est_se3))
    rmse = ape.get_statistic(metrics.StatisticsType.rmse)

    est_origin = copy.deepcopy(est)
    est_origin.align_origin(ref)
    ape_o = metrics.APE(metrics.PoseRelation.translation_part)
    ape_o.process_data((ref, est_origin))
    mean_origin = ape_o.get_statistic(metrics.StatisticsType.mean)

    delta = rpe_delta_frames(est.timestamps)
    if est.num_poses > delta:
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta,
                          delta_unit=metrics.Unit.frames, all_pairs=False)
        rpe.process_data((ref, est))
        rpe_rmse = float(rpe.get_statistic(metrics.StatisticsType.rmse))
    else:
        rpe_rmse = float("nan")

    if tracked is None:
        untracked = 0.0
    else:
        tracked = np.asarray(tracked, dtype=bool)
        untracked = 100.0 * float(np.mean(~tracked)) if len(tracked) else 0.0
    return {"ate_mean_origin_m": float(mean_origin), "ate_rmse_se3_m": float(rmse),
            "rpe_trans_rmse_m": rpe_rmse, "rpe_delta_frames": delta,
            "untracked_pct": untracked, "n_frames": int(est.num_poses)}


def read_tracked(frames_csv: str | Path) -> np.ndarray:
    """The per-frame TRACKED mask from a SLAM ``frames.csv`` (column ``state``)."""
    with open(frames_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if rows and "state" not in rows[0]:
        raise EvalError(f"{frames_csv}: no 'state' column; is this a frames.csv written by advslam slam?")
    return np.array([r["state"] != "LOST" for r in rows], dtype=bool)


def evaluate(gt_path: str | Path, est_path: str | Path, frames_csv: str | Path | None = None) -> dict:
    """Evaluate TUM files. Untracked frames come from ``frames_csv`` (default: ``frames.csv`` beside
    the estimate); without one, every frame counts as tracked."""
    est_path = Path(est_path)
    if frames_csv is None and (est_path.parent / "frames.csv").is_file():
        frames_csv = est_path.parent / "frames.csv"
    tracked = read_tracked(frames_csv) if frames_csv is not None else None
    return evaluate_trajectories(read_tum(gt_path), read_tum(est_path), tracked)


def write_tum(path: str | Path, timestamps: np.ndarray, poses: list[np.ndarray]) -> None:
    """Write 4x4 camera-to-world poses as a TUM trajectory file (through evo's writer)."""
    traj = PoseTrajectory3D(poses_se3=[np.asarray(p, dtype=float) for p in poses],
                            timestamps=np.asarray(timestamps, dtype=float))
    file_interface.write_tum_trajectory_file(str(path), traj)
