"""Trajectory metrics, computed with evo exactly as ``evo_ape`` / ``evo_rpe`` compute them.

Keys (stable, used by the CLI, JSON outputs and reports):

- ``ate_mean_origin_m``: the study's metric, mean translational APE after aligning the first poses
  (``evo_ape tum GT EST --align_origin``), over all frames, untracked frames holding the last tracked pose;
- ``ate_rmse_se3_m``: TUM/evo standard, translational APE RMSE after SE(3) Umeyama alignment
  (``evo_ape tum GT EST --align``);
- ``rpe_trans_rmse_m``: translational RPE RMSE over a 1 s delta, expressed in frames from the median frame
  interval (``evo_rpe tum GT EST --delta N --delta_unit f``), since evo's deltas are frames or metres; NaN
  (``null`` in JSON) when the estimate is shorter than the delta;
- ``untracked_pct``: percentage of frames the tracker reported LOST;
- ``false_tracked_pct``: tracking honesty, the percentage of TRACKED frames whose motion since the previous
  TRACKED frame differs from groundtruth's motion over the same frames by more than ``false_tracked_dt_m``
  (5 cm) or ``false_tracked_dr_deg`` (5 deg), both thresholds in the output too; a relocalised frame is
  compared across its LOST gap, so a wrong relocalisation counts. Frames without a previous tracked frame
  (the first) are not counted. No evo metric does this (its RPE pairs frames by a fixed delta, not by the
  tracker's state), hence the few lines here;
- ``n_frames``: frames evaluated (estimate poses associated to groundtruth).

Both trajectory files are read by the TUM reader's one rule (:func:`advslam.data.tum._read_list`: comments,
CRLF, any whitespace accepted; time order, finite values and non-zero quaternions checked; a repeated
timestamp, as the official fr2 groundtruth files have, kept with every row, as evo keeps it), and a
``frames.csv`` must describe the same frames as the estimate: an error names the file and line instead of a
different ATE or a traceback from inside evo.
"""

from __future__ import annotations

import copy
import csv
import logging
from pathlib import Path

import numpy as np
from evo.core import geometry, metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from advslam.data.tum import read_pose_file
from advslam.errors import DataError, EvalError

logger = logging.getLogger(__name__)

#: evo's default association tolerance for TUM files (seconds).
MAX_DIFF = 0.01
KEYS = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "false_tracked_pct",
        "false_tracked_dt_m", "false_tracked_dr_deg", "n_frames")
#: A TRACKED frame is falsely tracked when its motion since the previous TRACKED frame is off groundtruth's by
#: more than this (m, deg): about 5x the frame-to-frame error of a working RGB-D tracker at 30 Hz.
FALSE_TRACKED_DT_M, FALSE_TRACKED_DR_DEG = 0.05, 5.0
#: SE(3) (Umeyama) alignment needs three poses; with two, the covariance is degenerate.
MIN_POSES = 3
#: A frames.csv row and an estimate pose are the same frame when their timestamps agree this closely (s);
#: frames.csv rounds to microseconds, and TUM frames are >= 30 ms apart.
TIMESTAMP_TOLERANCE = 1e-4


def _read_checked(path: str | Path) -> tuple[PoseTrajectory3D, np.ndarray]:
    """A TUM trajectory through evo's reader, after the TUM reader's checks; and the file line of each pose."""
    path = Path(path)
    if not path.is_file():
        raise EvalError(f"{path}: trajectory file not found")
    try:
        lines, ts, vals = read_pose_file(path, repeats="all")
    except DataError as exc:
        raise EvalError(f"not a TUM trajectory: {exc}") from exc
    # The trajectory evo's own reader builds (file_interface.read_tum_trajectory_file: the same rows, floats
    # parsed the same way, quaternions rolled to w first), from rows read by the TUM reader's rule: evo's csv
    # reader refuses real files' shapes it accepts (two spaces between fields, an indented comment).
    traj = PoseTrajectory3D(vals[:, :3], np.roll(vals[:, 3:7], 1, axis=1), ts,
                            name=file_interface.name_from_file(str(path)))
    return traj, lines


def read_tum(path: str | Path) -> PoseTrajectory3D:
    """A TUM-format trajectory through evo's reader, with a clear error for a bad file."""
    return _read_checked(path)[0]


def rpe_delta_frames(timestamps: np.ndarray, seconds: float = 1.0) -> int:
    """How many frames make ``seconds`` at the sequence's median frame rate (at least 1)."""
    if len(timestamps) < 2:
        return 1
    return max(1, int(round(seconds / float(np.median(np.diff(timestamps))))))


def false_tracked(traj_ref: PoseTrajectory3D, traj_est: PoseTrajectory3D, tracked: np.ndarray | None = None,
                  max_diff: float = MAX_DIFF, max_dt: float = FALSE_TRACKED_DT_M,
                  max_dr: float = FALSE_TRACKED_DR_DEG) -> tuple[float, np.ndarray]:
    """``(percentage, flags)``: which TRACKED estimate poses (``flags[i]`` per pose of ``traj_est``) moved
    since the previous TRACKED pose differently from groundtruth by more than ``max_dt`` m or ``max_dr`` deg.
    Poses without groundtruth within ``max_diff`` s are skipped (neither counted nor a previous pose)."""
    n = traj_est.num_poses
    tracked = np.ones(n, bool) if tracked is None else np.asarray(tracked, dtype=bool)
    i_est, i_ref = sync.matching_time_indices(traj_est.timestamps, traj_ref.timestamps, max_diff)
    gt_of = dict(zip(i_est, i_ref))
    flags = np.zeros(n, bool)
    counted = 0
    prev = None
    for i in range(n):
        if not tracked[i] or i not in gt_of:
            continue
        if prev is not None:
            est_rel = np.linalg.inv(traj_est.poses_se3[prev]) @ traj_est.poses_se3[i]
            gt_rel = np.linalg.inv(traj_ref.poses_se3[gt_of[prev]]) @ traj_ref.poses_se3[gt_of[i]]
            E = np.linalg.inv(gt_rel) @ est_rel
            dr = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
            flags[i] = np.linalg.norm(E[:3, 3]) > max_dt or dr > max_dr
            counted += 1
        prev = i
    return (100.0 * float(flags.sum()) / counted if counted else 0.0), flags


def evaluate_trajectories(traj_ref: PoseTrajectory3D, traj_est: PoseTrajectory3D,
                          tracked: np.ndarray | None = None, max_diff: float = MAX_DIFF,
                          degenerate_ok: bool = False) -> dict:
    """The metric dict for an estimate against a reference (both evo trajectories); ``tracked`` is the
    tracker's state per pose of ``traj_est`` (None: every pose tracked).

    An estimate whose positions do not span a plane (a run lost from its first frames holds one pose) has no
    SE(3) alignment: an error, or with ``degenerate_ok`` (a SLAM run's own record, where that is a result, not
    a mistake) ``ate_rmse_se3_m = nan`` with ``se3_degenerate = True``; the study's origin-aligned ATE and the
    untracked share are still defined."""
    if traj_est.num_poses < MIN_POSES:
        raise EvalError(f"estimate has {traj_est.num_poses} poses; need at least {MIN_POSES} to evaluate "
                        "(SE(3) alignment is undetermined with fewer)")
    if tracked is not None and len(tracked) and not np.asarray(tracked, dtype=bool).any():
        raise EvalError(f"no frame of the {len(tracked)} was tracked (the map never initialised: too short a "
                        "sequence, or no frame with features and depth); there is no trajectory to evaluate")
    try:
        ref, est = sync.associate_trajectories(traj_ref, traj_est, max_diff=max_diff)
    except sync.SyncException as exc:
        raise EvalError(f"cannot associate estimate with groundtruth within {max_diff} s: {exc}") from exc
    if est.num_poses < MIN_POSES:
        raise EvalError(f"only {est.num_poses} estimate poses match groundtruth timestamps within {max_diff} s; "
                        f"need at least {MIN_POSES} (is the groundtruth of the same sequence?)")

    est_se3 = copy.deepcopy(est)
    degenerate = False
    try:
        est_se3.align(ref, correct_scale=False)
    except geometry.GeometryException as exc:  # e.g. every estimated position the same point or on one line
        if not degenerate_ok:
            raise EvalError(f"cannot align the estimate to groundtruth ({exc}); the estimated positions do not "
                            "span a plane - did the tracker ever move?") from exc
        degenerate = True
    if degenerate:
        rmse = float("nan")
    else:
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

    false_pct, _ = false_tracked(traj_ref, traj_est, tracked, max_diff)
    if tracked is None:
        untracked = 0.0
    else:
        tracked = np.asarray(tracked, dtype=bool)
        untracked = 100.0 * float(np.mean(~tracked)) if len(tracked) else 0.0
    return {"ate_mean_origin_m": float(mean_origin), "ate_rmse_se3_m": float(rmse),
            "rpe_trans_rmse_m": rpe_rmse, "rpe_delta_frames": delta,
            "untracked_pct": untracked, "false_tracked_pct": false_pct, "false_tracked_dt_m": FALSE_TRACKED_DT_M,
            "false_tracked_dr_deg": FALSE_TRACKED_DR_DEG, "n_frames": int(est.num_poses),
            "se3_degenerate": degenerate}


def read_tracked(frames_csv: str | Path, timestamps: np.ndarray | None = None,
                 pose_lines: np.ndarray | None = None, est_path: str | Path = "the estimate") -> np.ndarray:
    """The per-frame TRACKED mask from a SLAM ``frames.csv`` (column ``state``). With the estimate's
    ``timestamps``, the file must have one row per pose at the same times (a frames.csv left beside an
    estimate by another run would otherwise give a wrong untracked percentage)."""
    frames_csv = Path(frames_csv)
    if not frames_csv.is_file():
        raise EvalError(f"{frames_csv}: frames file not found; pass the frames.csv written by `advslam slam` "
                        "with the estimate, or leave out --frames")
    with open(frames_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if rows and "state" not in rows[0]:
        raise EvalError(f"{frames_csv}: no 'state' column; is this a frames.csv written by advslam slam?")
    if timestamps is not None:
        if len(rows) != len(timestamps):
            raise EvalError(f"{frames_csv}: {len(rows)} rows but {est_path} has {len(timestamps)} poses; "
                            "the frames file belongs to another run - pass the matching one with --frames")
        if rows and "timestamp" in rows[0]:
            for k, (row, t) in enumerate(zip(rows, timestamps)):
                try:
                    ok = abs(float(row["timestamp"]) - t) <= TIMESTAMP_TOLERANCE
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    where = f"{est_path}:{pose_lines[k]}" if pose_lines is not None else f"pose {k} of {est_path}"
                    raise EvalError(f"{frames_csv}:{k + 2}: timestamp {row['timestamp']!r} does not match "
                                    f"{where} ({t:.6f}); the frames file belongs to another run - pass the "
                                    "matching one with --frames")
    return np.array([r["state"] != "LOST" for r in rows], dtype=bool)


def evaluate(gt_path: str | Path, est_path: str | Path, frames_csv: str | Path | None = None) -> dict:
    """Evaluate TUM files. Untracked frames come from ``frames_csv`` (default: ``frames.csv`` beside
    the estimate), which must list the estimate's frames; without one, every frame counts as tracked."""
    est_path = Path(est_path)
    if frames_csv is None and (est_path.parent / "frames.csv").is_file():
        frames_csv = est_path.parent / "frames.csv"
    traj_ref = read_tum(gt_path)
    traj_est, pose_lines = _read_checked(est_path)
    tracked = None
    if frames_csv is not None:
        tracked = read_tracked(frames_csv, traj_est.timestamps, pose_lines, est_path)
    return evaluate_trajectories(traj_ref, traj_est, tracked)


def write_tum(path: str | Path, timestamps: np.ndarray, poses: list[np.ndarray]) -> None:
    """Write 4x4 camera-to-world poses as a TUM trajectory file (through evo's writer)."""
    traj = PoseTrajectory3D(poses_se3=[np.asarray(p, dtype=float) for p in poses],
                            timestamps=np.asarray(timestamps, dtype=float))
    file_interface.write_tum_trajectory_file(str(path), traj)
