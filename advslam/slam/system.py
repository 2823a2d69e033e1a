"""The SLAM system, ORB-SLAM2's ``System``: the front end, then tracking, local mapping and loop closing.

:class:`Slam` owns what the stages share (the map, the frame records, the camera, the feature extractor and
the dense odometry) and wires them as ORB-SLAM2's ``System`` does: each frame's features (:meth:`Slam.extract`)
go to tracking (:mod:`advslam.slam.tracking`), which asks local mapping (:mod:`advslam.slam.local_mapping`)
for a keyframe when it needs one; each keyframe goes to the loop closer (:mod:`advslam.slam.loop` through the
hook of :mod:`advslam.slam.loophook`). The knobs are :class:`~advslam.slam.config.SlamConfig`'s, the output
:class:`~advslam.slam.records.SlamResult`. :func:`track` runs a whole sequence; :mod:`advslam.slam.run`
records and evaluates it.

Departures from ORB-SLAM2: one tracking thread with local mapping in it, and the BA and the loop's pose
graph in worker processes that land at fixed frames, so a run is bit-reproducible; the front end may run a
frame ahead in a thread (:func:`lookahead`). A rolling-shutter camera's frame (its ``readout_s``) is first
rectified to a global shutter with the motion model's rate: its keypoints and its odometry image
(:mod:`advslam.slam.shutter`; ``rolling_shutter=False`` takes frames as recorded).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from advslam.data.camera import Camera
from advslam.data.tum import Frame
from advslam.errors import SlamError
from advslam.slam.config import SlamConfig
from advslam.slam.features import Features, make_extractor
from advslam.slam.geometry import sample_depth, undistort_points
from advslam.slam.local_mapping import LocalMapping
from advslam.slam.loophook import LoopCloser, apply_correction
from advslam.slam.map import Map
from advslam.slam.records import FrameRecord, SlamResult
from advslam.slam.shutter import rectify_keypoints
from advslam.slam.tracking import Tracking, depth_message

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


class Slam:
    """Online RGB-D SLAM: feed frames in order with :meth:`process`, read :meth:`result` at any time."""

    def __init__(self, camera: Camera, config: SlamConfig | None = None, loop: LoopCloser | None = None,
                 share_features: bool = False):
        """``loop``: a loop closer (:class:`~advslam.slam.loophook.LoopCloser`), called when the profile
        has loop closure. ``share_features``: read recorded frames' features from the feature cache
        (:mod:`advslam.slam.feature_cache`; the same bits, computed once for every run)."""
        self.config = config or SlamConfig()
        c = self.config
        # Without compensation the tracker sees a global shutter: one switch for keypoints and odometry.
        self.camera = camera if c.rolling_shutter else dataclasses.replace(camera, readout_s=0.0)
        self.extractor = make_extractor(c.features, top_k=c.top_k, threshold=c.threshold,
                                        num_threads=c.num_threads)
        self.feature_cache = None
        if share_features:
            from advslam.slam.feature_cache import FeatureCache

            self.feature_cache = FeatureCache(self.extractor)
        self.odometry = None
        if c.use_odometry:
            from advslam.slam.odometry import RgbdOdometry

            self.odometry = RgbdOdometry(self.camera, scale=c.odom_scale, iterations=c.odom_iterations,
                                         min_fitness=c.odom_min_fitness, threads=1 if c.deterministic else None)
        self.map = Map()
        self.records: list[FrameRecord] = []
        self.odo_image = None  # the frame being processed's odometry pyramid (from extract)
        self.tracking = Tracking(self)
        if c.use_loop_closure and loop is None:
            from advslam.slam.loop import LoopCloser as BowLoopCloser

            loop = BowLoopCloser(c.features, camera, seed=c.seed, background=c.loop_background)
        self.loop = loop if c.use_loop_closure else None
        self.n_loop_corrections = 0
        self._loop_finished = False
        self._ba_landed = (0.0, 0)  #: (seconds, iterations) of a background BA a probe landed for the next frame
        self._no_depth = 0
        self.mapping = self.tracking.mapping = LocalMapping(self, self.tracking)

    def _check_frame(self, frame: Frame) -> None:
        h, w = self.camera.height, self.camera.width
        if frame.rgb is None or frame.rgb.shape[:2] != (h, w) or frame.depth is None or frame.depth.shape != (h, w):
            raise SlamError(f"frame {frame.index} ({frame.rgb_path}): rgb {getattr(frame.rgb, 'shape', None)} / "
                            f"depth {getattr(frame.depth, 'shape', None)} do not match camera "
                            f"{self.camera.name} ({w}x{h})")

    def extract(self, frame: Frame) -> tuple[Features, float, list | None]:
        """Check ``frame`` and run the front end on it: ``(features, seconds, odometry image)``, the last the
        dense odometry's prepared pyramid of the frame (None without odometry, or for a rolling-shutter
        camera, whose pyramid needs the tracker's rate and is made in :meth:`process`). They depend on the
        image alone, never on the tracker's state, so :func:`track` may extract the next frame's while this
        one is tracked (``prefetch``), which also takes the pyramid's ~2.5 ms off the tracking path."""
        self._check_frame(frame)
        if self.feature_cache is not None and frame.recorded:
            # the seconds of the extraction when it was computed: a frame's cost, whether or not it was cached
            feats, seconds = self.feature_cache.extract(frame.rgb)
        else:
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
        feats, t_features, self.odo_image = self.extract(frame) if extracted is None else extracted.result()
        with _one_blas_thread():
            return self._process(frame, feats, t0, t_features)

    def _process(self, frame: Frame, feats: Features, t0: float, t_features: float) -> FrameRecord:
        c = self.config
        rec = FrameRecord(index=frame.index, timestamp=float(frame.timestamp))
        self.mapping.land_due_ba(rec)
        rec.t_ba, rec.work = rec.t_ba + self._ba_landed[0], rec.work + self._ba_landed[1]  # landed by a probe
        self._ba_landed = (0.0, 0)
        rec.t_features = t_features
        rec.n_keypoints = len(feats)
        depth_ok = np.isfinite(frame.depth) & (frame.depth > 0)
        rec.valid_depth_pct = 100.0 * float(depth_ok.mean())
        has_depth = rec.valid_depth_pct >= 100.0 * c.min_valid_depth
        if not has_depth:
            self._no_depth += 1
            if self._no_depth == 1 or self._no_depth % 50 == 0:
                logger.warning("frame %d (%s): %s; tracking it by PnP only, no keyframe (%d such frame(s) so far)",
                               frame.index, frame.depth_path, depth_message(rec, c), self._no_depth)
        uv = undistort_points(self.camera, feats.keypoints)
        if self.camera.readout_s:
            # The motion model's rate (None: no two tracked frames before this one: taken as recorded).
            omega = self.tracking.shutter_rate
            if omega is not None:
                uv = rectify_keypoints(self.camera, uv, feats.keypoints[:, 1], omega)
            if self.odometry is not None:
                self.odo_image = self.odometry.prepare(frame.rgb, frame.depth, omega)
        z = sample_depth(frame.depth, feats.keypoints) if has_depth else np.zeros(len(feats))
        self.tracking.track(frame, rec, feats, uv, z, has_depth)
        rec.t_total = time.perf_counter() - t0
        self.tracking.append(rec)
        return rec

    def probe(self, frame: Frame) -> tuple[str, int]:
        """What this SLAM would publish for ``frame`` (its tracking state and the map points it tracked) without
        keeping it: a copy of the tracker and its map processes the frame and is dropped. The copy shares the
        front end (read-only) and runs no loop closing, BA or feature cache: what it publishes is decided before
        them. For the query attacker (:mod:`advslam.attacks.query`); dense odometry keeps a frame pyramid of its
        own, so a profile with it has no probe."""
        import copy

        if self.odometry is not None:
            raise SlamError(f"probe: profile {self.config.profile!r} runs dense odometry, whose state the copy would "
                            "share; query a profile without it (orbslam2)")
        memo: dict = {id(self.extractor): self.extractor, id(self.camera): self.camera,
                      id(self.config): dataclasses.replace(self.config, use_ba=False, use_loop_closure=False)}
        for unused in (self.loop, self.feature_cache, self.mapping.ba):
            if unused is not None:
                memo[id(unused)] = None
        # A background BA due now would land before this frame is tracked: land it on the live SLAM first (the
        # same result at the same frame), so the copy tracks against the map the live SLAM will; its cost goes to
        # the frame's record.
        ba = self.mapping.ba
        if ba is not None and ba.pending and len(self.records) - self.mapping.ba_frame >= self.config.ba_lag_frames:
            landed = FrameRecord(index=frame.index, timestamp=float(frame.timestamp))
            self.mapping.collect_ba(landed)
            self._ba_landed = (self._ba_landed[0] + landed.t_ba, self._ba_landed[1] + landed.work)
        twin = copy.deepcopy(self, memo)
        feats, _, twin.odo_image = twin.extract(frame)
        with _one_blas_thread():
            rec = twin._process(frame, feats, time.perf_counter(), 0.0)
        return rec.state, int(rec.n_inliers)

    def apply_loop(self, corr, rec: FrameRecord | None) -> None:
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
        self.mapping.finish()
        if self.loop is not None and not self._loop_finished and len(self.map):
            self._loop_finished = True
            self.apply_loop(self.loop.finish(self.map), None)

    def result(self) -> SlamResult:
        self.finish()
        n = len(self.records)
        poses = np.tile(np.eye(4), (n, 1, 1))
        tracked = np.array([r.tracked for r in self.records], dtype=bool)
        last = None
        for i, r in enumerate(self.records):
            if r.tracked:
                last = self.tracking.world_pose(r)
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
          prefetch: bool = False, share_features: bool = False,
          on_start: Callable[[Slam], None] | None = None) -> SlamResult:
    """Run the tracker over ``frames`` and return its records and trajectory; no file is read or written here
    (:mod:`advslam.slam.run` records and evaluates). ``on_record(index, record)`` is called after each frame,
    before the next one is read: the run log streams rows this way, and the online attack schedules observe
    SLAM's per-frame time. ``prefetch``: extract each next frame's features beside tracking
    (:func:`lookahead`: the same result, sooner when a core is free); it reads the source one frame early,
    so only for a source that does not react to ``on_record``. ``share_features``: as in :class:`Slam`; not for
    a source that reacts to the SLAM's per-frame time, which a cached frame would shorten."""
    config = config or SlamConfig()
    if hasattr(frames, "__len__") and len(frames) < 2:
        raise SlamError(f"the sequence has {len(frames)} frame(s); SLAM needs at least 2 "
                        "(check --start / --max-frames)")
    if config.defense is not None:  # the SLAM's input stage: every frame, attacked or not
        from advslam.defenses import parse_defense
        from advslam.defenses.stage import defend_frames

        frames = defend_frames(frames, parse_defense(config.defense), config.seed)
    slam = Slam(camera, config, loop=loop, share_features=share_features)
    if on_start is not None:  # e.g. the query attacker, which probes the live SLAM (Slam.probe)
        on_start(slam)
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
