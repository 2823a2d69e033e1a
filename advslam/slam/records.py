"""What the SLAM reports: one :class:`FrameRecord` per input frame (a row of ``frames.csv``) and the run's
:class:`SlamResult`. ORB-SLAM2 keeps the same per frame in ``Tracking`` (``mlRelativeFramePoses``,
``mlpReferences``, ``mlbLost``); here each record carries the inliers, timings and the state machine's reason
too, so an attacked run can be read frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from advslam.slam.state import PoseSource, TrackingState


@dataclass
class FrameRecord:
    """What the tracker did with one input frame (one row of ``frames.csv``)."""

    index: int
    timestamp: float
    state: str = TrackingState.LOST.value
    pose: np.ndarray | None = None  #: the online estimate (T_wc), None when LOST
    n_keypoints: int = 0
    n_matches: int = 0
    n_inliers: int = 0  #: inliers of the final feature pose (the local-map stage when it ran)
    n_motion_inliers: int = 0  #: inliers of the motion-model stage (local-map tracking)
    n_ref_inliers: int = 0  #: PnP inliers against the reference keyframe (its fallback, or the vo tracker)
    rmse_px: float = float("nan")  #: RMS reprojection error of the final inliers, in keypoint sigmas (px at sigma 1)
    motion_dt: float = float("nan")  #: feature pose vs the motion model's prediction (m), NaN: no prediction
    motion_dr: float = float("nan")  #: the same in rotation (deg)
    t_features: float = 0.0
    t_matching: float = 0.0
    t_pnp: float = 0.0
    t_odometry: float = 0.0
    t_ba: float = 0.0
    t_total: float = 0.0
    work: int = 0  #: deterministic work count: matches + RANSAC iterations + optimiser iterations
    frames_since_lost: int = 0
    keyframe: bool = False
    ref_keyframe: int = -1
    relocalized: bool = False
    pose_source: str = PoseSource.NONE.value
    odom_fitness: float = float("nan")
    valid_depth_pct: float = 0.0
    reason: str = ""
    rel_pose: np.ndarray | None = field(default=None, repr=False)  #: T_kf_c, follows the keyframe's refinement

    @property
    def tracked(self) -> bool:
        return self.state == TrackingState.TRACKED.value


@dataclass
class SlamResult:
    records: list[FrameRecord]
    timestamps: np.ndarray
    poses: np.ndarray  #: (N, 4, 4), one per input frame; LOST frames hold the last tracked pose
    tracked: np.ndarray  #: (N,) bool
    n_keyframes: int
    keyframe_indices: list[int] = field(default_factory=list)
    n_loop_corrections: int = 0
    n_culled_keyframes: int = 0  #: keyframes culled as redundant (not in ``n_keyframes``)
    metrics: dict = field(default_factory=dict)

    @property
    def fps(self) -> float:
        total = sum(r.t_total for r in self.records)
        return len(self.records) / total if total > 0 else float("nan")
