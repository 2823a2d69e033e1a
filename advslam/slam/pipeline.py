"""The attacked system: keyframe-based RGB-D SLAM on a CNN feature front end, ORB-SLAM2's back end class.

Per frame (profile ``full``/``orbslam2``, :mod:`advslam.slam.profiles`), tracking the local map as ORB-SLAM2
does (:mod:`advslam.slam.tracking`): predict the pose with a constant-velocity motion model, project the
landmarks of the reference keyframe and its covisible keyframes into it, match each to the keypoints within
a search radius, optimise the pose alone (robust, Huber); when that finds too little, fall back to matching
the reference keyframe's descriptors with PnP-RANSAC; then search the local map again from the pose found,
in a tighter radius, and optimise once more. ``n_motion_inliers`` / ``n_ref_inliers`` / ``n_inliers`` in
``frames.csv`` are the inliers of each stage. In ``full``, dense RGB-D odometry (Open3D, hybrid) against the
reference keyframe refines the feature pose. The state machine (:mod:`advslam.slam.state`) decides TRACKED
/ LOST and which estimate to keep: too few inliers, a pose far from the motion model's prediction or a high
reprojection error are LOST. A tracked frame that sees too little of its reference keyframe or moved far
from it becomes a keyframe; each insertion fuses the local map's unmatched landmarks into it (instead of
duplicating them) and its new landmarks into its covisible keyframes (ORB-SLAM2's SearchInNeighbors), culls
landmarks tracking rarely finds and covisible keyframes whose landmarks three other keyframes see (ORB-SLAM2's
culling, ``cull_keyframes``), calls the loop-closure hook (:mod:`advslam.slam.loophook`) and starts a
windowed bundle adjustment (:mod:`advslam.slam.ba`). While LOST, every frame is matched against the whole
keyframe database until one gives enough inliers (relocalisation). A rolling-shutter camera's frame (its
``readout_s``) is first rectified to a global shutter with the motion model's rate: its keypoints and its
odometry image (:mod:`advslam.slam.shutter`; ``rolling_shutter=False`` takes frames as recorded). Profile
``vo`` tracks frame-to-keyframe with PnP-RANSAC and never relocalises. Non-keyframes store their pose
relative to their reference keyframe, so the final trajectory follows the keyframes' refinement. The first
frame defines the world (identity).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from advslam.data.camera import Camera
from advslam.data.tum import Frame
from advslam.errors import SlamError
from advslam.slam.features import FEATURES, Features, make_extractor
from advslam.slam.geometry import backproject, pose_delta, sample_depth, solve_pnp, transform, undistort_points
from advslam.slam.loophook import LoopCloser, apply_correction
from advslam.slam.map import Keyframe, Map
from advslam.slam.matching import match_descriptors
from advslam.slam.profiles import PROFILES, SWITCHES
from advslam.slam.shutter import rectify_keypoints
from advslam.slam.state import MAP_INITIALISED, Evidence, PoseSource, TrackingState, TrackingStateMachine
from advslam.slam.tracking import KeypointIndex, max_descriptor_distance, optimize_pose, search_by_projection

logger = logging.getLogger(__name__)

_blas = None  # threadpoolctl's controller of the loaded BLAS libraries, made on first use


def _one_blas_thread():
    """A context in which numpy's and scipy's BLAS/LAPACK run on one thread. The tracker's matrices are small
    (a motion-only Jacobian is a few thousand rows by 6): a thread pool costs more than it saves there (an
    SVD in ``least_squares``: 0.3 ms on one thread, 10 ms with two BLAS threads while the cores are busy, as
    in a batch) and makes the result's last bits depend on the machine's core count."""
    global _blas
    if _blas is None:
        from threadpoolctl import ThreadpoolController

        _blas = ThreadpoolController()
    return _blas.limit(limits=1, user_api="blas")


@dataclass
class SlamConfig:
    """Every knob of the pipeline. ``profile`` (:data:`~advslam.slam.profiles.PROFILES`) sets the defaults of
    the ``use_*`` switches left at None; a switch set explicitly overrides it (the ablations)."""

    features: str = "xfeat"
    profile: str = "full"
    top_k: int = 1000
    threshold: float | None = None  #: detection threshold; None keeps the front end's default
    # matching
    ratio: float = 0.95
    min_similarity: float = 0.75
    max_hamming: int = 64
    # ablation switches (None: the profile's)
    use_pnp: bool = True
    use_odometry: bool | None = None
    use_ba: bool | None = None
    use_local_map: bool | None = None  #: ORB-SLAM2 local-map tracking; False: PnP against the reference keyframe
    use_relocalization: bool | None = None  #: False: after a loss only resume against the last keyframe
    use_loop_closure: bool | None = None  #: bag-of-words loop closure (advslam.slam.loop), or the closer given to Slam
    # local-map tracking (ORB-SLAM2's Tracking::TrackWithMotionModel / TrackLocalMap, RGB-D values); for a
    # multi-scale front end (ORB) each radius is times the sigma of the map point's predicted pyramid level
    search_radius_px: float = 15.0  #: guided search around the motion model's prediction, doubled if too few
    local_radius_px: float = 10.0  #: the second search from the pose found (ORB-SLAM2: th 3 x 2.5-4 px)
    reloc_radius_px: float = 15.0  #: the local-map search right after a relocalisation
    min_motion_matches: int = 20  #: fewer guided matches: retry at twice the radius, then the reference kf
    min_motion_inliers: int = 10  #: fewer optimised inliers: the motion model failed
    pose_rounds: int = 2  #: optimise / reclassify rounds of the motion-only optimisation
    cull_landmarks: bool = True  #: ORB-SLAM2's map-point culling at each keyframe insertion
    #: ORB-SLAM2's SearchInNeighbors at each insertion: the new keyframe's landmarks are fused into this many
    #: most covisible keyframes and 5 neighbours of each (ORB-SLAM2's RGB-D values); 0: off
    fuse_neighbours: int = 10
    fuse_max_hamming: int = 50  #: binary descriptors' distance for that fusion (ORB-SLAM2's TH_LOW)
    #: ORB-SLAM2's keyframe culling at each insertion: a covisible keyframe whose close landmarks are nearly
    #: all (``cull_kf_ratio``) seen by 3 other keyframes goes; keyframe 0 and a loop's keyframes stay
    cull_keyframes: bool = True
    cull_kf_ratio: float = 0.9
    #: ORB-SLAM2's ThDepth (close points): 40 baselines, 40 x bf / fx = 3.1 m on the Freiburg Kinects
    cull_kf_max_depth: float = 3.1
    # PnP
    reproj_px: float = 3.0
    ransac_iters: int = 200
    # dense odometry
    odom_scale: float = 0.5
    odom_iterations: tuple[int, ...] = (6, 4)
    odom_min_fitness: float = 0.3
    # state machine (see advslam.slam.state for the rules and why these values)
    min_inliers: int = 30
    weak_inliers: int = 12
    agree_dt: float = 0.03
    agree_dr: float = 2.0
    reloc_inliers: int = 50  #: inliers needed to relocalise and, for ``reloc_frames`` after, to stay tracked
    reloc_frames: int = 30  #: about a second at 30 Hz (ORB-SLAM2's mMaxFrames = fps)
    max_motion_dt: float = 0.10
    max_motion_dr: float = 10.0
    max_rmse_px: float = 1.5
    # keyframes / local map / BA
    #: new keyframe when the frame tracks fewer of the reference keyframe's landmarks than this fraction of
    #: what the first frame after it tracked (ORB-SLAM's test, against a baseline our keyframe sets itself)
    kf_min_tracked_ratio: float = 0.7
    kf_max_new_landmarks: int = 600  #: best-scored new landmarks per keyframe (bounds the map and BA)
    kf_max_translation: float = 0.10
    kf_max_rotation_deg: float = 10.0
    #: keyframes of the local map when no frame has tracked since the map started or was lost (the
    #: reference keyframe and its most covisible ones); once a frame tracks, ORB-SLAM2's local keyframes
    #: around its matches, at most ``tracking_keyframes`` (ORB-SLAM2: 80)
    local_keyframes: int = 10
    tracking_keyframes: int = 80
    ba_window: int = 10
    ba_iterations: int = 5
    #: landmarks per windowed BA; None: every landmark the window's keyframes see twice, as ORB-SLAM2 takes.
    #: A cap bounds the worker's time but, once the map keeps its points (ORB-SLAM2's culling of recent
    #: points only), it leaves out most of them: at 1000, three seeds on the fr1_rpy head gave xfeat/full
    #: 0.035-0.038 m and 0.5-1 % false-tracked, against 0.028-0.029 m and 0 % with every landmark
    #: (``benchmarks/slam_accuracy.py --set ba_max_landmarks=1000``). Each window keyframe gets a fair share
    #: of a cap: at 500 a window of 10 gave the newest 50 against tracking's ~200 inliers
    ba_max_landmarks: int | None = None
    #: a keyframe joins the BA window when it shares this many landmarks with the newest; 1 (the default)
    #: takes the most covisible ones whatever they share. ORB-SLAM2's covisibility edge, 15, measured mixed
    #: (issue 10's closing notes): better for orb and xfeat/full on the fr1_rpy head, worse for
    #: xfeat/orbslam2 there, and on the synthetic return-to-start sequence it lost frames 1 does not
    ba_min_covisible: int = 1
    #: run BA in a worker process beside tracking; its result is applied ``ba_lag_frames`` frames later (or
    #: at the next keyframe, or at the end, whichever is first), so a run does not depend on the worker's
    #: speed. False: BA runs in line, at insertion.
    ba_background: bool = True
    #: None: long enough for a BA (~70 ms on 2 cores) to finish beside tracking: 4 frames of the fast
    #: classical front end (~40 ms each), 1 of a CNN front end (>= 100 ms). Shorter lags track better.
    ba_lag_frames: int | None = None
    #: solve a loop's pose graph in a worker process beside tracking (ORB-SLAM2's LoopClosing thread); the
    #: correction lands at the next keyframe (or at the end), so a run does not depend on the worker's speed.
    #: False: the pose graph is solved in line, at the keyframe that closed the loop.
    loop_background: bool = True
    # relocalization
    reloc_min_inliers: int = 30  #: PnP-RANSAC inliers of a candidate keyframe before its guided search
    reloc_max_keyframes: int | None = None  #: None: the whole keyframe database
    reloc_candidates: int = 5  #: keyframes with most descriptor matches that get a PnP-RANSAC
    reloc_ratio: float = 0.75  #: the ratio test against a candidate keyframe (ORB-SLAM2's relocalisation value)
    # input checks
    min_valid_depth: float = 0.05  #: fraction of pixels with depth needed to start or add keyframes
    min_init_points: int = 50
    num_threads: int | None = None
    #: bit-identical runs: the dense odometry runs on one thread (its multi-threaded reductions are not
    #: reproducible, and the tracker's decisions amplify 1e-6 m into 1e-3 m of ATE over a sequence).
    #: False trades that for speed: about 8 ms a frame on 2 cores.
    deterministic: bool = True
    #: rectify each frame of a rolling-shutter camera (``Camera.readout_s`` > 0: TUM's fr1 and fr2 Kinects) to
    #: a global shutter with the motion model's rate (:mod:`advslam.slam.shutter`). On the fr1_rpy head (60
    #: deg/s on average) it takes xfeat/full from 0.027 to 0.017 m ATE; False: every frame as recorded.
    rolling_shutter: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise SlamError(f"unknown feature front end {self.features!r}; choose one of {list(FEATURES)}")
        if self.profile not in PROFILES:
            raise SlamError(f"unknown SLAM profile {self.profile!r}; choose one of {list(PROFILES)}")
        for name in SWITCHES:
            if getattr(self, name) is None:
                setattr(self, name, PROFILES[self.profile][name])
        if not (self.use_pnp or self.use_odometry):
            raise SlamError("use_pnp and use_odometry are both off: nothing would estimate a pose")
        self.odom_iterations = tuple(int(i) for i in self.odom_iterations)
        if self.ba_lag_frames is None:
            self.ba_lag_frames = 4 if self.features == "orb" else 1
        if self.ba_lag_frames < 1:
            raise SlamError(f"ba_lag_frames must be >= 1 (got {self.ba_lag_frames})")
        for name in ("fuse_neighbours", "fuse_max_hamming"):
            if getattr(self, name) < 0:
                raise SlamError(f"{name} must be >= 0 (got {getattr(self, name)})")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["odom_iterations"] = list(self.odom_iterations)
        return d

    @property
    def mode(self) -> str:
        parts = [p for p, on in (("pnp", self.use_pnp), ("odometry", self.use_odometry)) if on]
        return "+".join(parts) + ("+ba" if self.use_ba else "") + ("+localmap" if self.use_local_map else "")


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


class Slam:
    """Online RGB-D SLAM: feed frames in order with :meth:`process`, read :meth:`result` at any time."""

    def __init__(self, camera: Camera, config: SlamConfig | None = None, loop: LoopCloser | None = None):
        """``loop``: a loop closer (:class:`~advslam.slam.loophook.LoopCloser`), called when the profile
        has loop closure."""
        self.config = config or SlamConfig()
        c = self.config
        # Without compensation the tracker sees a global shutter: one switch for keypoints and odometry.
        self.camera = camera if c.rolling_shutter else dataclasses.replace(camera, readout_s=0.0)
        self.extractor = make_extractor(c.features, top_k=c.top_k, threshold=c.threshold,
                                        num_threads=c.num_threads)
        self.odometry = None
        if c.use_odometry:
            from advslam.slam.odometry import RgbdOdometry

            self.odometry = RgbdOdometry(self.camera, scale=c.odom_scale, iterations=c.odom_iterations,
                                         min_fitness=c.odom_min_fitness, threads=1 if c.deterministic else None)
        self.machine = TrackingStateMachine(c.min_inliers, c.weak_inliers, c.agree_dt, c.agree_dr,
                                            reloc_inliers=c.reloc_inliers, max_motion_dt=c.max_motion_dt,
                                            max_motion_dr=c.max_motion_dr, max_rmse_px=c.max_rmse_px)
        if c.use_loop_closure and loop is None:
            from advslam.slam.loop import LoopCloser as BowLoopCloser

            loop = BowLoopCloser(c.features, camera, seed=c.seed, background=c.loop_background)
        self.loop = loop if c.use_loop_closure else None
        self.n_loop_corrections = 0
        self._loop_finished = False
        self._reloc_at: int | None = None  # record count at the last relocalisation
        self._velocity: np.ndarray | None = None  # the predicted motion to the frame being tracked
        self._rate = None  # (rotation vector, translation) per second, as last tracked; None: no motion model
        self._shutter_rate = None  # the rolling shutter's rate (rad/s) for the next frame; None: as recorded
        self.map = Map()
        self.records: list[FrameRecord] = []
        self.ref: Keyframe | None = None
        self._last_tracked: list[int] = []  # record indices of the last two tracked frames
        self._no_depth = 0
        self._odo_image = None  # the frame being processed's odometry pyramid (from extract)
        self._local_cache: tuple | None = None  # (key, ids, positions, descriptors, scales) of the local map
        self._tracked: frozenset | None = None  # the landmarks the last tracked frame matched (None: lost)
        self._ba = None
        self._ba_frame = 0  # record count when the BA in flight was submitted
        if c.use_ba and c.ba_background:
            from advslam.slam.ba import BackgroundBA

            self._ba = BackgroundBA(self.map, camera)

    # ------------------------------------------------------------------ helpers
    def _match(self, d0: np.ndarray, d1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        return match_descriptors(d0, d1, ratio=c.ratio, min_similarity=c.min_similarity,
                                 max_hamming=c.max_hamming)

    def world_pose(self, rec: FrameRecord) -> np.ndarray:
        """A tracked record's current pose: its keyframe's (refined) pose times its relative pose."""
        return self.map.keyframe(rec.ref_keyframe).T_wc @ rec.rel_pose

    def _motion_model(self) -> tuple[np.ndarray, bool]:
        """``(pose, has_velocity)``: ORB-SLAM2's constant-velocity prediction, the last frame's current pose
        times the last inter-frame motion scaled to this frame's interval (:meth:`_set_velocity`), when the
        last two frames were tracked (and the last was no relocalisation); else the last tracked pose."""
        last = self.world_pose(self.records[self._last_tracked[-1]])
        if self._velocity is not None and self._last_tracked[-1] == len(self.records) - 1:
            return last @ self._velocity, True
        return last, False

    def _set_velocity(self, rec: FrameRecord) -> None:
        """The motion since the previous record as tracked, per second (rotation vector, translation): TUM's
        frame intervals vary by +-20 %, which at fr1_rpy's 3 deg a frame is a degree of prediction error.

        The rate is frozen here, as ORB-SLAM2's ``mVelocity`` is at the end of a frame, while the prediction
        starts from the last frame's pose as it is when the next frame comes (:meth:`_motion_model`, its
        ``UpdateLastFrame``). Re-reading the rate after a BA landed would count the BA's correction of the
        newest keyframe as motion and extrapolate it (measured, xfeat on the fr1_rpy head, three seeds: ATE
        0.027-0.028 -> 0.037-0.040 m, and frames LOST as implausible)."""
        prev = self.records[-2] if len(self.records) >= 2 else None
        self._velocity = None
        self._rate = None
        if rec.tracked and prev is not None and prev.tracked and not rec.relocalized \
                and rec.timestamp > prev.timestamp:
            from scipy.spatial.transform import Rotation

            # Both through their keyframes' current poses: a BA that landed at this frame's keyframe insertion
            # moved the one and not yet the other's online estimate.
            D = np.linalg.inv(self.world_pose(prev)) @ self.world_pose(rec)
            dt = rec.timestamp - prev.timestamp
            self._rate = (Rotation.from_matrix(D[:3, :3]).as_rotvec() / dt, D[:3, 3] / dt)
        self._shutter_rate = None
        if self._rate is not None and self.camera.readout_s:
            # The rolling shutter's rate over the last two intervals when the frame before tracked too: a pose's
            # error enters a rate as error / baseline, and a wrong rate shears the next frame and every landmark
            # it creates (measured on the fr1_rpy head, xfeat/full: with the one-interval rate the run fell
            # into a wrong pose in the fast stretch at some readouts and not at others).
            first = self.records[-3] if len(self.records) >= 3 else None
            if first is not None and first.tracked and not prev.relocalized and prev.timestamp > first.timestamp:
                R = self.world_pose(first)[:3, :3].T @ self.world_pose(rec)[:3, :3]
                self._shutter_rate = Rotation.from_matrix(R).as_rotvec() / (rec.timestamp - first.timestamp)
            else:
                self._shutter_rate = self._rate[0]

    def _predict_for(self, timestamp: float) -> None:
        """Scale the velocity to the interval up to the new frame (``_velocity``, used by :meth:`_motion_model`)."""
        self._velocity = None
        if self._rate is None:
            return
        from scipy.spatial.transform import Rotation

        dt = timestamp - self.records[-1].timestamp
        if dt <= 0:
            return
        V = np.eye(4)
        V[:3, :3] = Rotation.from_rotvec(self._rate[0] * dt).as_matrix()
        V[:3, 3] = self._rate[1] * dt
        self._velocity = V

    def _check_frame(self, frame: Frame) -> None:
        h, w = self.camera.height, self.camera.width
        if frame.rgb is None or frame.rgb.shape[:2] != (h, w) or frame.depth is None or frame.depth.shape != (h, w):
            raise SlamError(f"frame {frame.index} ({frame.rgb_path}): rgb {getattr(frame.rgb, 'shape', None)} / "
                            f"depth {getattr(frame.depth, 'shape', None)} do not match camera "
                            f"{self.camera.name} ({w}x{h})")

    # ------------------------------------------------------------------ per frame
    def extract(self, frame: Frame) -> tuple[Features, float, list | None]:
        """Check ``frame`` and run the front end on it: ``(features, seconds, odometry image)``, the last the
        dense odometry's prepared pyramid of the frame (None without odometry, or for a rolling-shutter
        camera, whose pyramid needs the tracker's rate and is made in :meth:`process`). They depend on the
        image alone, never on the tracker's state, so :func:`track` may extract the next frame's while this
        one is tracked (``prefetch``), which also takes the pyramid's ~2.5 ms off the tracking path."""
        self._check_frame(frame)
        t = time.perf_counter()
        feats = self.extractor(frame.rgb)  # the front end keeps its threads (torch, OpenCV)
        seconds = time.perf_counter() - t
        # A rolling shutter's frame is rectified with the tracker's rate, known only when its turn comes.
        odo = None if self.odometry is None or self.camera.readout_s else self.odometry.prepare(frame.rgb, frame.depth)
        return feats, seconds, odo

    def process(self, frame: Frame, extracted: Future | None = None) -> FrameRecord:
        """Track one frame (online) and return its record. ``extracted``: a future of :meth:`extract` for
        this frame, started earlier beside tracking; ``t_total`` then counts the wait for it, not its run."""
        t0 = time.perf_counter()
        feats, t_features, self._odo_image = self.extract(frame) if extracted is None else extracted.result()
        with _one_blas_thread():
            return self._process(frame, feats, t0, t_features)

    def _process(self, frame: Frame, feats: Features, t0: float, t_features: float) -> FrameRecord:
        c = self.config
        rec = FrameRecord(index=frame.index, timestamp=float(frame.timestamp))
        if self._ba is not None and self._ba.pending and len(self.records) - self._ba_frame >= c.ba_lag_frames:
            self._collect_ba(rec)
        rec.t_features = t_features
        rec.n_keypoints = len(feats)
        depth_ok = np.isfinite(frame.depth) & (frame.depth > 0)
        rec.valid_depth_pct = 100.0 * float(depth_ok.mean())
        has_depth = rec.valid_depth_pct >= 100.0 * c.min_valid_depth
        if not has_depth:
            self._no_depth += 1
            if self._no_depth == 1 or self._no_depth % 50 == 0:
                logger.warning("frame %d (%s): %s; tracking it by PnP only, no keyframe (%d such frame(s) so far)",
                               frame.index, frame.depth_path, self._depth_msg(rec), self._no_depth)
        uv = undistort_points(self.camera, feats.keypoints)
        if self.camera.readout_s:
            # The motion model's rate (None: no two tracked frames before this one: taken as recorded).
            omega = self._shutter_rate
            if omega is not None:
                uv = rectify_keypoints(self.camera, uv, feats.keypoints[:, 1], omega)
            if self.odometry is not None:
                self._odo_image = self.odometry.prepare(frame.rgb, frame.depth, omega)
        z = sample_depth(frame.depth, feats.keypoints) if has_depth else np.zeros(len(feats))

        if self.records:
            self._predict_for(rec.timestamp)
        if self.ref is None:
            self._initialize(frame, rec, feats, uv, z, has_depth)
        elif self.machine.state is TrackingState.LOST and c.use_relocalization:
            self._relocalize(frame, rec, feats, uv, z, has_depth)
        else:  # tracking; and in a profile without relocalisation, resuming against the last keyframe
            self._track(frame, rec, feats, uv, z, has_depth)
        rec.t_total = time.perf_counter() - t0
        self.records.append(rec)
        self._set_velocity(rec)
        if rec.tracked:
            self._last_tracked = (self._last_tracked + [len(self.records) - 1])[-2:]
        return rec

    def _depth_msg(self, rec: FrameRecord) -> str:
        return (f"only {rec.valid_depth_pct:.1f}% of pixels have valid depth "
                f"(< {100 * self.config.min_valid_depth:.0f}%)")

    def _initialize(self, frame, rec, feats, uv, z, has_depth) -> None:
        n_depth = int((z > 0).sum())
        if not has_depth or n_depth < self.config.min_init_points:
            why = self._depth_msg(rec) if not has_depth else \
                f"{n_depth} keypoints with depth (< {self.config.min_init_points}) to start the map"
            d = self.machine.commit(TrackingState.LOST, PoseSource.NONE, why)
            self._fill_decision(rec, d)
            return
        T = np.eye(4)
        kf = self._insert_keyframe(frame, rec, feats, uv, z, T, {}, self._odo_image)
        d = self.machine.commit(TrackingState.TRACKED, PoseSource.PNP, MAP_INITIALISED)
        self._fill_decision(rec, d)
        self._set_pose(rec, kf, T)
        rec.keyframe = True
        logger.debug("initialised the map at frame %d with %d landmarks", frame.index, len(self.map.landmarks))

    def _fill_decision(self, rec: FrameRecord, d) -> None:
        rec.state = d.state.value
        rec.pose_source = d.source.value
        rec.frames_since_lost = d.frames_since_lost
        rec.reason = d.reason

    def _set_pose(self, rec: FrameRecord, kf: Keyframe, T_wc: np.ndarray) -> None:
        rec.pose = T_wc
        rec.ref_keyframe = kf.id
        rec.rel_pose = np.linalg.inv(kf.T_wc) @ T_wc

    def _pnp_against(self, feats: Features, uv: np.ndarray, ids: np.ndarray, P: np.ndarray, D: np.ndarray, rec):
        t = time.perf_counter()
        i_cur, i_lm = self._match(feats.descriptors, D)
        rec.t_matching += time.perf_counter() - t
        rec.n_matches = max(rec.n_matches, len(i_cur))
        rec.work += len(i_cur)
        t = time.perf_counter()
        pnp = solve_pnp(self.camera, P[i_lm], uv[i_cur], reproj_px=self.config.reproj_px,
                        max_iters=self.config.ransac_iters, seed=self.config.seed)
        rec.t_pnp += time.perf_counter() - t
        rec.work += pnp.iterations
        matches = {int(i_cur[k]): int(ids[i_lm[k]]) for k in pnp.inliers} if pnp.ok else {}
        return pnp, matches

    def _refine(self, rec, src, kf: Keyframe, T_init: np.ndarray):
        """Odometry against ``kf`` from ``T_init``: (ok, T_wc)."""
        t = time.perf_counter()
        r = self.odometry.refine(src, kf.odo_image, np.linalg.inv(kf.T_wc) @ T_init)
        rec.t_odometry += time.perf_counter() - t
        rec.work += self.odometry.work
        rec.odom_fitness = r.fitness
        return r.ok, kf.T_wc @ r.T_target_source

    def _local_map(self, ref: Keyframe, tracked: frozenset | None = None):
        """The local map's landmarks. With ``tracked`` (the landmarks the last tracked frame matched):
        ORB-SLAM2's local keyframes around them (:meth:`Map.tracking_keyframes`); without (no frame tracked
        since the map started or was lost, or a relocalisation candidate): ``ref`` and its covisible
        keyframes. Rebuilt only when that keyframe set or the map changes."""
        c = self.config
        if tracked:
            local = self.map.tracking_keyframes(ref, tracked, c.tracking_keyframes)
        else:
            local = self.map.local_keyframes(ref, c.local_keyframes)
        key = (tuple(kf.id for kf in local), self.map.edits, self.map.version)
        if self._local_cache is None or self._local_cache[0] != key:
            self._local_cache = (key, *self.map.local_landmarks(local))
        return self._local_cache[1:]

    def _max_distance(self, feats: Features) -> float:
        c = self.config
        return max_descriptor_distance(feats.binary, c.max_hamming, c.min_similarity)

    def _guided(self, rec, T: np.ndarray, ids, P, D, S, feats, uv, z, index: KeypointIndex, radius: float):
        """Search the map points ``(ids, P, D)`` around their projection into ``T`` among the frame's keypoints
        (``index``, over ``uv``) and optimise the pose on the matches: ``(fit, matches {keypoint: landmark
        id})``, fit None when too few matched."""
        c = self.config
        t = time.perf_counter()
        i_kp, i_lm, _ = search_by_projection(self.camera, T, P, D, index, feats.descriptors, radius,
                                             c.ratio, self._max_distance(feats), S)
        rec.t_matching += time.perf_counter() - t
        rec.n_matches = max(rec.n_matches, len(i_kp))
        rec.work += len(i_kp)
        if len(i_kp) < 6:
            return None, {}
        t = time.perf_counter()
        fit = optimize_pose(self.camera, T, P[i_lm], uv[i_kp], z[i_kp], rounds=c.pose_rounds,
                            sigma_px=feats.sigmas(i_kp))
        rec.t_pnp += time.perf_counter() - t
        rec.work += fit.iterations
        matches = {int(i_kp[k]): int(ids[i_lm[k]]) for k in fit.inliers}
        return fit, matches

    def _track_local_map(self, rec, feats, uv, z, T_pred: np.ndarray, radius_last: float, strong: int):
        """ORB-SLAM2's tracking: motion model (guided search of the local map around ``T_pred``), then the
        local map again from the pose found, in ``radius_last``, unless the motion model already succeeded at
        its first radius (its search was of the same local map). When that ends below ``strong`` inliers (the
        state machine's bar), the reference keyframe (descriptor matching + PnP-RANSAC, then the local map)
        gets its chance too (ORB-SLAM2 tries it only when the motion model fails outright; a second opinion
        costs one RANSAC on the rare weak frame), and the stage with more inliers wins. ``(T_wc, matches,
        fit)``; T_wc None when no stage found a pose."""
        c = self.config
        ids, P, D, S = self._local_map(self.ref, self._tracked)
        index = KeypointIndex(uv, feats.sigma, feats.pyramid)

        def n(f):
            return 0 if f is None else len(f.inliers)

        fit, matches = self._guided(rec, T_pred, ids, P, D, S, feats, uv, z, index, c.search_radius_px)
        first_ok = n(fit) >= c.min_motion_matches
        if not first_ok:
            fit2, m2 = self._guided(rec, T_pred, ids, P, D, S, feats, uv, z, index, 2 * c.search_radius_px)
            if n(fit2) > n(fit):
                fit, matches = fit2, m2
        rec.n_motion_inliers = n(fit)
        if n(fit) < c.min_motion_inliers:
            fit, matches = None, {}
        elif not first_ok:
            fit2, m2 = self._guided(rec, fit.T_wc, ids, P, D, S, feats, uv, z, index, radius_last)
            if n(fit2) >= n(fit):
                fit, matches = fit2, m2
        if n(fit) < strong:
            rids, rP, rD, _ = self.map.local_landmarks([self.ref])
            pnp, m = self._pnp_against(feats, uv, rids, rP, rD, rec)
            rec.n_ref_inliers = len(m)
            if pnp.ok:
                fit2, m2 = self._guided(rec, pnp.T_wc, ids, P, D, S, feats, uv, z, index, radius_last)
                if n(fit2) > n(fit):
                    fit, matches = fit2, m2
        if fit is None:
            return None, {}, None
        self._count_visible(ids, P, fit.T_wc, matches)
        return fit.T_wc, matches, fit

    def _count_visible(self, ids, P, T_wc, matches) -> None:
        """ORB-SLAM2's per-landmark statistics for culling: predicted visible in a tracked frame, found there."""
        from advslam.slam.geometry import project

        uv, zc = project(self.camera, T_wc, P)
        vis = (zc > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < self.camera.width) & (uv[:, 1] >= 0) \
            & (uv[:, 1] < self.camera.height)
        for lid in ids[vis]:
            self.map.landmarks[int(lid)].visible += 1
        for lid in matches.values():
            self.map.landmarks[lid].found += 1

    def _track(self, frame, rec, feats, uv, z, has_depth) -> None:
        c = self.config
        ref = self.ref
        T_feat, matches, fit = None, {}, None
        T_pred, has_velocity = self._motion_model()
        recently = self._reloc_at is not None and len(self.records) - self._reloc_at <= c.reloc_frames
        if c.use_pnp and c.use_local_map:
            T_feat, matches, fit = self._track_local_map(rec, feats, uv, z, T_pred,
                                                         c.reloc_radius_px if recently else c.local_radius_px,
                                                         c.reloc_inliers if recently else c.min_inliers)
            if fit is not None:
                rec.rmse_px = fit.rmse_px
        elif c.use_pnp:  # frame-to-keyframe (vo): the reference keyframe's landmarks
            ids, P, D, _ = self.map.local_landmarks([ref])
            pnp, matches = self._pnp_against(feats, uv, ids, P, D, rec)
            rec.n_ref_inliers = len(matches)
            T_feat = pnp.T_wc if pnp.ok else None
        n_inl = len(matches)
        rec.n_inliers = n_inl
        if T_feat is not None and has_velocity:
            rec.motion_dt, rec.motion_dr = pose_delta(T_pred, T_feat)
        src = self._odo_image if has_depth else None  # None too without odometry
        odom_ok, T_odo = None, None
        if src is not None:
            odom_ok, T_odo = self._refine(rec, src, ref, T_feat if T_feat is not None else T_pred)
        dt = dr = float("inf")
        if T_feat is not None and odom_ok:
            dt, dr = pose_delta(T_feat, T_odo)
        d = self.machine.update(Evidence(n_inl, c.use_pnp, odom_ok, dt, dr, motion_dt=rec.motion_dt,
                                         motion_dr=rec.motion_dr, rmse_px=rec.rmse_px,
                                         recently_relocalized=recently))
        self._fill_decision(rec, d)
        if d.state is TrackingState.LOST:
            self._tracked = None
            return
        T = T_odo if d.source is PoseSource.ODOMETRY else T_feat
        self._set_pose(rec, ref, T)
        self._tracked = frozenset(matches.values()) or None
        if has_depth and self._need_keyframe(ref, T, matches):
            self._insert_keyframe(frame, rec, feats, uv, z, T, matches, self._odo_image)

    def _need_keyframe(self, ref: Keyframe, T: np.ndarray, matches: dict[int, int]) -> bool:
        c = self.config
        dt, dr = pose_delta(ref.T_wc, T)
        if dt > c.kf_max_translation or dr > c.kf_max_rotation_deg:
            return True
        if not c.use_pnp:
            return False
        tracked = int(np.isin(np.fromiter(matches.values(), np.int64, len(matches)), ref.landmark_ids).sum())
        if ref.baseline_tracked is None:
            ref.baseline_tracked = tracked
            return False
        return tracked < c.kf_min_tracked_ratio * ref.baseline_tracked

    def _insert_keyframe(self, frame, rec, feats, uv, z, T, matches, odo_image) -> Keyframe:
        c = self.config
        if self._ba is not None and self._ba.pending:
            # The previous keyframe's BA lands now, before this keyframe changes the map; the new keyframe's
            # pose follows its reference keyframe's correction.
            T_ref = self.ref.T_wc.copy()
            if self._collect_ba(rec):
                T = self.ref.T_wc @ np.linalg.inv(T_ref) @ T
        kf = Keyframe(id=self.map.next_keyframe_id, frame_index=frame.index, timestamp=float(frame.timestamp),
                      T_wc=T.copy(), features=feats, uv=uv, z=z, landmark_ids=np.full(len(feats), -1, np.int64),
                      odo_image=odo_image)
        self.map.add_keyframe(kf)
        for kp, lid in matches.items():
            if lid in self.map.landmarks:
                self.map.observe(lid, kf, kp)
        if c.use_local_map and self.ref is not None:
            self._fuse(kf)
        # Keypoints come sorted by score, so the first ones are the strongest.
        new = np.flatnonzero((z > 0) & (kf.landmark_ids < 0))[: c.kf_max_new_landmarks]
        if len(new):
            pts = transform(T, backproject(self.camera, uv[new], z[new]))
            for kp, p in zip(new, pts):
                self.map.add_landmark(p, feats.descriptors[kp], kf, int(kp),
                                      float("nan") if feats.sigma is None else float(feats.sigma[kp] * z[kp]))
        if c.fuse_neighbours and c.use_local_map and len(self.map) > 1:
            self._fuse_neighbours(kf)
        rec.keyframe = True
        if c.cull_landmarks and c.use_local_map:  # no BA in flight here: the worker's problem names landmarks
            self.map.cull_landmarks(kf.id)
        if c.cull_keyframes and c.use_local_map:  # (nor keyframes)
            self._cull_keyframes(kf)
        if self.loop is not None:
            self._apply_loop(self.loop.on_keyframe(self.map, kf), rec)
        if c.use_ba and len(self.map) >= 2:
            from advslam.slam.ba import apply, build_problem, solve

            t = time.perf_counter()
            problem = build_problem(self.map, self.camera, window=c.ba_window, max_iterations=c.ba_iterations,
                                    max_landmarks=c.ba_max_landmarks, min_covisible=c.ba_min_covisible)
            if problem is not None and self._ba is not None:
                self._ba.submit(problem)
                self._ba_frame = len(self.records)
            elif problem is not None:
                rec.work += apply(self.map, self.camera, problem, solve(problem)).iterations
            rec.t_ba += time.perf_counter() - t
        self.ref = kf
        if rec.pose is not None:
            self._set_pose(rec, kf, kf.T_wc.copy())
        return kf

    def _cull_keyframes(self, kf: Keyframe) -> int:
        """ORB-SLAM2's keyframe culling over the new keyframe's covisibility neighbours (:meth:`Map.neighbours`:
        sharing 15 landmarks; one sharing a couple across a revisit is not tested), most covisible first and
        one after another (a culled keyframe's observations no longer count for the next): a redundant one
        (:meth:`Map.redundant_keyframe`) leaves the map and the loop closer's database. Keyframe 0 (the world)
        and the keyframes of a loop (its edges, or one in flight) stay, as in ORB-SLAM2. The frames that
        referred to a culled keyframe are re-expressed relative to its parent, so their poses keep following
        the map's refinement. The parent is the *earlier* keyframe sharing most landmarks with it (the
        spanning tree of :mod:`advslam.slam.posegraph` and of ORB-SLAM2, where a keyframe hangs off an older
        one), else the latest earlier one: a later keyframe can share as many points after a revisit, but a
        loop correction moves it with the far end of the loop, and the re-parented frames would jump with it
        (measured: fr1_rpy head, xfeat/orbslam2, frames 4-10 moved 0.24 m against frames 1-3)."""
        c = self.config
        covis = self.map.neighbours(kf)
        keep = {0, kf.id} | set(getattr(self.loop, "protected", lambda: ())())
        culled = 0
        for kid in sorted(covis, key=lambda k: (-covis[k], -k)):
            if kid in keep:
                continue
            old = self.map.keyframe(kid)
            if not self.map.redundant_keyframe(old, c.cull_kf_max_depth, ratio=c.cull_kf_ratio):
                continue
            near = {k: n for k, n in self.map.covisible(old).items() if k < kid}
            self.map.remove_keyframe(kid)
            if near:
                parent = max(near, key=lambda k: (near[k], k))
            else:  # keyframe 0 is never culled, so an earlier keyframe exists
                parent = max(k.id for k in self.map.keyframes if k.id < kid)
            self._reparent(old, self.map.keyframe(parent))
            if hasattr(self.loop, "remove"):
                self.loop.remove(kid)
            culled += 1
        return culled

    def _reparent(self, old: Keyframe, parent: Keyframe) -> None:
        M = np.linalg.inv(parent.T_wc) @ old.T_wc
        for rec in self.records:
            if rec.ref_keyframe == old.id:
                rec.ref_keyframe, rec.rel_pose = parent.id, M @ rec.rel_pose
        if self.ref is old:
            self.ref = parent

    def _fuse(self, kf: Keyframe) -> int:
        """Map-point fusion before a new keyframe creates landmarks (ORB-SLAM2's Fuse, into the new keyframe):
        the local map's landmarks that tracking did not match become observations of the keyframe's free
        keypoints instead of duplicate landmarks (:meth:`_fuse_into`). Returns how many."""
        ids, P, D, S = self._local_map(self.ref, self._tracked)
        return self._fuse_into(kf, ids, P, D, S, self._max_distance(kf.features))

    def _fuse_neighbours(self, kf: Keyframe) -> int:
        """The forward half of ORB-SLAM2's ``LocalMapping::SearchInNeighbors``, once the new keyframe's landmarks
        exist: they are fused into its ``fuse_neighbours`` most covisible keyframes and the 5 best neighbours
        of each (ORB-SLAM2's 10 and 5 for RGB-D), so a point an older keyframe saw but had no landmark for
        (its keypoint past ``kf_max_new_landmarks``, or its landmark culled) links the two. With binary
        descriptors the match must be within ORB-SLAM2's fusion distance (``fuse_max_hamming``, its TH_LOW).
        Not carried over, both measured (issue 10's notes): the backward half (the neighbours' landmarks
        into the new keyframe) changes nothing after :meth:`_fuse`, which already searched the wider local
        map; and merging two landmarks that meet at one keypoint (ORB-SLAM2's ``Replace``) made every run
        worse: the merged pairs lay a median 2 cm and one in five over 5 cm apart. A fused landmark takes the
        descriptor of the keyframe it was fused into, as every observation does (:meth:`Map.observe`):
        keeping the new keyframe's, or ORB-SLAM2's most distinctive one of all its views, measured worse on
        both heads and the revisit probe. Returns how many."""
        c = self.config
        first = self.map._ranked_neighbours(kf)[: c.fuse_neighbours]
        targets = list(first)
        for kid in first:
            targets += [k for k in self.map._ranked_neighbours(self.map.keyframe(kid))[:5]
                        if k != kf.id and k not in targets]
        max_distance = self._max_distance(kf.features)
        if kf.features.binary:
            max_distance = min(max_distance, float(c.fuse_max_hamming))
        fused = 0
        for kid in targets:
            ids, P, D, S = self.map.local_landmarks([kf])
            fused += self._fuse_into(self.map.keyframe(kid), ids, P, D, S, max_distance)
        return fused

    def _fuse_into(self, kf: Keyframe, ids, P, D, S, max_distance: float) -> int:
        """ORB-SLAM2's ``ORBmatcher::Fuse`` of the landmarks ``(ids, P, D, S)`` into ``kf``'s free keypoints:
        each landmark ``kf`` does not observe yet is searched around its projection (3 px, ORB-SLAM2's
        radius) among the free keypoints with depth, and a match whose stereo reprojection error passes the
        chi-square gate becomes an observation instead of a duplicate landmark. Returns how many."""
        from advslam.slam.ba import BF
        from advslam.slam.geometry import project
        from advslam.slam.tracking import CHI2_STEREO

        seen = set(kf.landmark_ids[kf.landmark_ids >= 0].tolist())
        keep = np.array([int(i) not in seen and int(i) in self.map.landmarks for i in ids], bool)
        free = np.flatnonzero((kf.landmark_ids < 0) & (kf.z > 0))
        if not keep.any() or not len(free):
            return 0
        ids, P, D, S = ids[keep], P[keep], D[keep], S[keep]
        sig = kf.features.sigma
        index = KeypointIndex(kf.uv[free], None if sig is None else sig[free], kf.features.pyramid)
        i_kp, i_lm, _ = search_by_projection(self.camera, kf.T_wc, P, D, index, kf.features.descriptors[free],
                                             3.0, self.config.ratio, max_distance, S)
        if not len(i_kp):
            return 0
        kp = free[i_kp]
        uv, zc = project(self.camera, kf.T_wc, P[i_lm])
        with np.errstate(divide="ignore", invalid="ignore"):
            e2 = ((uv - kf.uv[kp]) ** 2).sum(axis=1) + (BF / zc - BF / kf.z[kp]) ** 2
        ok = np.flatnonzero(e2 < CHI2_STEREO * np.asarray(kf.features.sigmas(kp)) ** 2)
        for k in ok:
            self.map.observe(int(ids[i_lm[k]]), kf, int(kp[k]))
        return len(ok)

    def _collect_ba(self, rec: FrameRecord) -> bool:
        """Wait for the background BA and apply it; its time and iterations count to ``rec``."""
        t = time.perf_counter()
        stats = self._ba.collect()
        rec.t_ba += time.perf_counter() - t
        if stats is not None:
            rec.work += stats.iterations
        return stats is not None

    def _apply_loop(self, corr, rec: FrameRecord | None) -> None:
        if corr is None:
            return
        n = apply_correction(self.map, corr)
        self.n_loop_corrections += 1
        logger.info("loop correction %d moved %d keyframe(s)%s", self.n_loop_corrections, n,
                    f": {corr.reason}" if corr.reason else "")
        if rec is not None:
            rec.reason += f"; loop correction ({n} keyframes)"

    def finish(self) -> None:
        """Land the bundle adjustment still in flight, then the loop closer's last word (called by
        :meth:`result`; the loop closer's ``finish`` runs once)."""
        with _one_blas_thread():
            self._finish()

    def _finish(self) -> None:
        if self._ba is not None and self._ba.pending and self.records:
            self._collect_ba(self.records[-1])
        if self.loop is not None and not self._loop_finished and len(self.map):
            self._loop_finished = True
            self._apply_loop(self.loop.finish(self.map), None)

    def _relocalize(self, frame, rec, feats, uv, z, has_depth) -> None:
        """ORB-SLAM2's relocalisation over the keyframe database: the keyframes with most descriptor matches
        get a PnP-RANSAC; the best is refined by a guided search of its local map, and the frame relocalises
        when that ends with ``reloc_inliers`` inliers."""
        c = self.config
        best = (None, {}, None)
        kfs = self.map.keyframes if c.reloc_max_keyframes is None else self.map.keyframes[-c.reloc_max_keyframes:]
        if len(feats) >= c.reloc_min_inliers:
            scored = []
            t = time.perf_counter()
            for kf in reversed(kfs):
                obs = kf.observed()
                if len(obs) < c.reloc_min_inliers:
                    continue
                i_cur, i_kf = match_descriptors(feats.descriptors, kf.features.descriptors[obs], ratio=c.reloc_ratio,
                                                min_similarity=c.min_similarity, max_hamming=c.max_hamming)
                rec.work += len(i_cur)
                if len(i_cur) >= c.reloc_min_inliers:
                    scored.append((len(i_cur), kf.id, kf, obs[i_kf], i_cur))
            rec.t_matching += time.perf_counter() - t
            # Most matches first; the newer keyframe on ties (reversed order above, so a stable sort by count).
            scored.sort(key=lambda e: (-e[0], -e[1]))
            for _, _, kf, kps, i_cur in scored[: c.reloc_candidates]:
                ids = kf.landmark_ids[kps]
                P = np.array([self.map.landmarks[int(i)].position for i in ids])
                t = time.perf_counter()
                pnp = solve_pnp(self.camera, P, uv[i_cur], reproj_px=c.reproj_px, max_iters=c.ransac_iters,
                                seed=c.seed)
                rec.t_pnp += time.perf_counter() - t
                rec.work += pnp.iterations
                if pnp.ok and len(pnp.inliers) > len(best[1]):
                    best = (kf, {int(i_cur[k]): int(ids[k]) for k in pnp.inliers}, pnp)
        kf, matches, pnp = best
        rec.n_ref_inliers = len(matches)
        T = None
        if kf is not None and len(matches) >= c.reloc_min_inliers:
            if c.use_local_map:
                lids, lP, lD, lS = self._local_map(kf)
                fit, matches = self._guided(rec, pnp.T_wc, lids, lP, lD, lS, feats, uv, z,
                                            KeypointIndex(uv, feats.sigma, feats.pyramid), c.reloc_radius_px)
                if fit is not None:
                    T, rec.rmse_px = fit.T_wc, fit.rmse_px
                    self._count_visible(lids, lP, T, matches)
            else:
                T = pnp.T_wc
        rec.n_inliers = len(matches) if T is not None else 0
        # ORB-SLAM2's bar. An agreeing dense odometry is no second opinion here: started at the candidate pose,
        # it stays near it wherever the views overlap a little (a fr1_rpy frame relocalised 80 deg off that way).
        source, agree = PoseSource.PNP, False
        if T is not None and rec.n_inliers >= c.min_inliers and self.odometry is not None and has_depth:
            ok, T_odo = self._refine(rec, self._odo_image, kf, T)
            agree = ok and self.machine.agree(Evidence(rec.n_inliers, True, ok, *pose_delta(T, T_odo)))
            if agree:
                T, source = T_odo, PoseSource.ODOMETRY
        if T is None or rec.n_inliers < c.reloc_inliers:
            d = self.machine.commit(TrackingState.LOST, PoseSource.NONE,
                                    f"relocalization: best keyframe gave {rec.n_inliers} inliers "
                                    f"(< {c.reloc_inliers})" if len(feats) else "no features")
            self._fill_decision(rec, d)
            return
        d = self.machine.commit(TrackingState.TRACKED, source, f"relocalized on keyframe {kf.id} "
                                f"(frame {kf.frame_index}) with {len(matches)} inliers")
        self._fill_decision(rec, d)
        rec.relocalized = True
        self._reloc_at = len(self.records)
        self.ref = kf
        self._set_pose(rec, kf, T)
        self._tracked = frozenset(matches.values()) or None

    # ------------------------------------------------------------------ output
    def result(self) -> SlamResult:
        self.finish()
        n = len(self.records)
        poses = np.tile(np.eye(4), (n, 1, 1))
        tracked = np.array([r.tracked for r in self.records], dtype=bool)
        last = None
        for i, r in enumerate(self.records):
            if r.tracked:
                last = self.world_pose(r)
            if last is not None:
                poses[i] = last
        first = int(np.argmax(tracked)) if tracked.any() else n
        if first < n:
            poses[:first] = poses[first]
        return SlamResult(records=list(self.records), timestamps=np.array([r.timestamp for r in self.records]),
                          poses=poses, tracked=tracked, n_keyframes=len(self.map),
                          keyframe_indices=[kf.frame_index for kf in self.map.keyframes],
                          n_loop_corrections=self.n_loop_corrections, n_culled_keyframes=self.map.n_culled)


def lookahead(slam: Slam, frames: Iterable[Frame]) -> Iterator[tuple[Frame, Future]]:
    """``(frame, future of slam.extract(frame))``, the front end one frame ahead: while the tracker works on
    frame i, a thread extracts frame i+1's features (the CNN and OpenCV release the GIL, and the tracker
    uses about one core). The features are the same bits either way, so a run's records and trajectory are
    too; the frame source is read one frame early, which an online attack schedule (reacting to the last
    record) forbids."""
    it = iter(frames)
    with ThreadPoolExecutor(1, thread_name_prefix="advslam-features") as pool:
        current = next(it, None)
        if current is None:
            return
        pending = pool.submit(slam.extract, current)
        for frame in it:
            following = pool.submit(slam.extract, frame)
            yield current, pending
            current, pending = frame, following
        yield current, pending


def track(frames: Sequence[Frame] | Iterable[Frame], camera: Camera, config: SlamConfig | None = None, *,
          on_record: Callable[[int, FrameRecord], None] | None = None, loop: LoopCloser | None = None,
          prefetch: bool = False) -> SlamResult:
    """Run the tracker over ``frames`` and return its records and trajectory; no file is read or written here
    (:mod:`advslam.slam.run` records and evaluates). ``on_record(index, record)`` is called after each frame,
    before the next one is read: the run log streams rows this way, and the online attack schedules observe
    SLAM's per-frame time. ``prefetch``: extract each next frame's features beside tracking
    (:func:`lookahead`: the same result, sooner when a core is free); it reads the source one frame early,
    so only for a source that does not react to ``on_record``."""
    config = config or SlamConfig()
    if hasattr(frames, "__len__") and len(frames) < 2:
        raise SlamError(f"the sequence has {len(frames)} frame(s); SLAM needs at least 2 "
                        "(check --start / --max-frames)")
    slam = Slam(camera, config, loop=loop)
    source = lookahead(slam, frames) if prefetch else ((f, None) for f in frames)
    with contextlib.closing(source):  # on an error, the thread finishes its frame before this returns
        for frame, extracted in source:
            rec = slam.process(frame, extracted)
            if on_record is not None:
                on_record(frame.index, rec)
    result = slam.result()
    if len(result.records) < 2:
        raise SlamError(f"only {len(result.records)} frame(s) were processed; SLAM needs at least 2")
    return result
