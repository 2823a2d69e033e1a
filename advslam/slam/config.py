"""Every knob of the SLAM, grouped by the ORB-SLAM2 stage that reads it.

:class:`SlamConfig` corresponds to ORB-SLAM2's settings file plus the constants its ``Tracking``,
``LocalMapping`` and ``LoopClosing`` hard-code. Departures: ``profile`` and the ``use_*`` switches select
a back end (:mod:`advslam.slam.profiles`: ``full`` adds dense odometry, ``vo`` drops the local map), which
ORB-SLAM2 has no notion of, and ``deterministic`` trades speed for bit-identical runs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from advslam.errors import SlamError
from advslam.slam.features import FEATURES
from advslam.slam.profiles import PROFILES, SWITCHES


@dataclass
class SlamConfig:
    """Every knob of the pipeline. ``profile`` (:data:`~advslam.slam.profiles.PROFILES`) sets the defaults of
    the ``use_*`` switches left at None; a switch set explicitly overrides it (the ablations)."""

    # --- the system: front end, back-end profile, run mode (advslam.slam.system)
    features: str = "xfeat"
    profile: str = "full"
    top_k: int = 1000
    threshold: float | None = None  #: detection threshold; None keeps the front end's default
    num_threads: int | None = None
    #: bit-identical runs: the dense odometry runs on one thread (its multi-threaded reductions are not
    #: reproducible, and the tracker's decisions amplify 1e-6 m into 1e-3 m of ATE over a sequence).
    #: False trades that for speed: about 8 ms a frame on 2 cores.
    deterministic: bool = True
    #: rectify each frame of a rolling-shutter camera (``Camera.readout_s`` > 0: TUM's fr1 and fr2 Kinects) to
    #: a global shutter with the motion model's rate (:mod:`advslam.slam.shutter`). On the fr1_rpy head (60
    #: deg/s on average) it takes xfeat/full from 0.027 to 0.017 m ATE; False: every frame as recorded.
    rolling_shutter: bool = True
    #: an input defense applied to every RGB frame before the SLAM sees it (:mod:`advslam.defenses`, e.g.
    #: ``jpeg:75+median:3``); None: frames as they come
    defense: str | None = None
    seed: int = 0
    # ablation switches (None: the profile's)
    use_pnp: bool = True
    use_odometry: bool | None = None
    use_ba: bool | None = None
    use_local_map: bool | None = None  #: ORB-SLAM2 local-map tracking; False: PnP against the reference keyframe
    use_relocalization: bool | None = None  #: False: after a loss only resume against the last keyframe
    use_loop_closure: bool | None = None  #: bag-of-words loop closure (advslam.slam.loop), or the closer given to Slam
    # input checks
    min_valid_depth: float = 0.05  #: fraction of pixels with depth needed to start or add keyframes
    min_init_points: int = 50

    # --- tracking (advslam.slam.tracking): matching
    ratio: float = 0.95
    min_similarity: float = 0.75
    max_hamming: int = 64
    # local-map tracking (ORB-SLAM2's Tracking::TrackWithMotionModel / TrackLocalMap, RGB-D values); for a
    # multi-scale front end (ORB) each radius is times the sigma of the map point's predicted pyramid level
    search_radius_px: float = 15.0  #: guided search around the motion model's prediction, doubled if too few
    local_radius_px: float = 10.0  #: the second search from the pose found (ORB-SLAM2: th 3 x 2.5-4 px)
    reloc_radius_px: float = 15.0  #: the local-map search right after a relocalisation
    min_motion_matches: int = 20  #: fewer guided matches: retry at twice the radius, then the reference kf
    min_motion_inliers: int = 10  #: fewer optimised inliers: the motion model failed
    pose_rounds: int = 2  #: optimise / reclassify rounds of the motion-only optimisation
    #: keyframes of the local map when no frame has tracked since the map started or was lost (the
    #: reference keyframe and its most covisible ones); once a frame tracks, ORB-SLAM2's local keyframes
    #: around its matches, at most ``tracking_keyframes`` (ORB-SLAM2: 80)
    local_keyframes: int = 10
    tracking_keyframes: int = 80
    # PnP
    reproj_px: float = 3.0
    ransac_iters: int = 200
    # dense odometry (profile full)
    odom_scale: float = 0.5
    odom_iterations: tuple[int, ...] = (6, 4)
    odom_min_fitness: float = 0.3
    # the LOST decision (see advslam.slam.state for the rules and why these values)
    min_inliers: int = 30
    weak_inliers: int = 12
    agree_dt: float = 0.03
    agree_dr: float = 2.0
    reloc_inliers: int = 50  #: inliers needed to relocalise and, for ``reloc_frames`` after, to stay tracked
    reloc_frames: int = 30  #: about a second at 30 Hz (ORB-SLAM2's mMaxFrames = fps)
    max_motion_dt: float = 0.10
    max_motion_dr: float = 10.0
    max_rmse_px: float = 1.5
    # relocalisation
    reloc_min_inliers: int = 30  #: PnP-RANSAC inliers of a candidate keyframe before its guided search
    reloc_max_keyframes: int | None = None  #: None: the whole keyframe database
    reloc_candidates: int = 5  #: keyframes with most descriptor matches that get a PnP-RANSAC
    reloc_ratio: float = 0.75  #: the ratio test against a candidate keyframe (ORB-SLAM2's relocalisation value)

    # --- local mapping (advslam.slam.local_mapping): the keyframe decision and insertion
    #: new keyframe when the frame tracks fewer of the reference keyframe's landmarks than this fraction of
    #: what the first frame after it tracked (ORB-SLAM's test, against a baseline our keyframe sets itself)
    kf_min_tracked_ratio: float = 0.7
    kf_max_new_landmarks: int = 600  #: best-scored new landmarks per keyframe (bounds the map and BA)
    kf_max_translation: float = 0.10
    kf_max_rotation_deg: float = 10.0
    # fusion and culling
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
    # windowed bundle adjustment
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

    # --- loop closing (advslam.slam.loop)
    #: solve a loop's pose graph in a worker process beside tracking (ORB-SLAM2's LoopClosing thread); the
    #: correction lands at the next keyframe (or at the end), so a run does not depend on the worker's speed.
    #: False: the pose graph is solved in line, at the keyframe that closed the loop.
    loop_background: bool = True

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise SlamError(f"unknown feature front end {self.features!r}; choose one of {list(FEATURES)}")
        if self.profile not in PROFILES:
            raise SlamError(f"unknown SLAM profile {self.profile!r}; choose one of {list(PROFILES)}")
        for name in SWITCHES:
            if getattr(self, name) is None:
                setattr(self, name, PROFILES[self.profile][name])
        if self.defense is not None:
            from advslam.defenses import parse_defense

            pipeline = parse_defense(self.defense)  # one message naming a bad spec, before any run starts
            self.defense = None if pipeline is None else pipeline.spec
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
