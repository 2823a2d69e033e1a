"""Local mapping, ORB-SLAM2's ``LocalMapping``: the keyframe decision and insertion, fusion, culling and the
windowed bundle adjustment.

A tracked frame that sees too little of its reference keyframe or moved far from it becomes a keyframe
(:meth:`LocalMapping.need_keyframe`, ORB-SLAM2's ``NeedNewKeyFrame``). Each insertion fuses the local map's
unmatched landmarks into it instead of duplicating them (ORB-SLAM2's ``Fuse``) and, once its new landmarks
exist, those into its covisible keyframes (the forward half of ``SearchInNeighbors``); culls the landmarks
tracking rarely finds (``MapPointCulling``) and the covisible keyframes whose landmarks three other keyframes
see (``KeyFrameCulling``); calls the loop-closure hook (:mod:`advslam.slam.loophook`) and starts a windowed
bundle adjustment (:mod:`advslam.slam.ba`).

Departures from ORB-SLAM2: insertion runs in the tracking thread, at the frame that asked for it, and the BA
in a worker process whose result lands a fixed number of frames later (``SlamConfig.ba_lag_frames``), so a
run does not depend on the worker's speed; the keyframe test's baseline is what the first frame after the
keyframe tracked, not ORB-SLAM2's reference-keyframe point count.
"""

from __future__ import annotations

import time

import numpy as np

from advslam.slam.geometry import backproject, pose_delta, transform
from advslam.slam.map import Keyframe
from advslam.slam.records import FrameRecord
from advslam.slam.search import KeypointIndex, search_by_projection


class LocalMapping:
    """The keyframes and landmarks of a :class:`~advslam.slam.system.Slam`'s map, kept as ORB-SLAM2's local
    mapping keeps them; it reads and sets the tracking's reference keyframe."""

    def __init__(self, system, tracking):
        self.system, self.tracking = system, tracking
        self.config, self.camera, self.map = system.config, system.camera, system.map
        self.ba = None
        self.ba_frame = 0  # record count when the BA in flight was submitted
        if self.config.use_ba and self.config.ba_background:
            from advslam.slam.ba import BackgroundBA

            self.ba = BackgroundBA(self.map, system.camera)

    def land_due_ba(self, rec: FrameRecord) -> None:
        """Apply the background BA once ``ba_lag_frames`` frames have passed since it was submitted."""
        if self.ba is not None and self.ba.pending \
                and len(self.system.records) - self.ba_frame >= self.config.ba_lag_frames:
            self.collect_ba(rec)

    def finish(self) -> None:
        """Land the BA still in flight, at the last record."""
        if self.ba is not None and self.ba.pending and self.system.records:
            self.collect_ba(self.system.records[-1])

    def need_keyframe(self, ref: Keyframe, T: np.ndarray, matches: dict[int, int]) -> bool:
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

    def insert_keyframe(self, frame, rec, feats, uv, z, T, matches, odo_image) -> Keyframe:
        c = self.config
        if self.ba is not None and self.ba.pending:
            # The previous keyframe's BA lands now, before this keyframe changes the map; the new keyframe's
            # pose follows its reference keyframe's correction.
            T_ref = self.tracking.ref.T_wc.copy()
            if self.collect_ba(rec):
                T = self.tracking.ref.T_wc @ np.linalg.inv(T_ref) @ T
        kf = Keyframe(id=self.map.next_keyframe_id, frame_index=frame.index, timestamp=float(frame.timestamp),
                      T_wc=T.copy(), features=feats, uv=uv, z=z, landmark_ids=np.full(len(feats), -1, np.int64),
                      odo_image=odo_image)
        self.map.add_keyframe(kf)
        for kp, lid in matches.items():
            if lid in self.map.landmarks:
                self.map.observe(lid, kf, kp)
        if c.use_local_map and self.tracking.ref is not None:
            self.fuse(kf)
        # Keypoints come sorted by score, so the first ones are the strongest.
        new = np.flatnonzero((z > 0) & (kf.landmark_ids < 0))[: c.kf_max_new_landmarks]
        if len(new):
            pts = transform(T, backproject(self.camera, uv[new], z[new]))
            for kp, p in zip(new, pts):
                self.map.add_landmark(p, feats.descriptors[kp], kf, int(kp),
                                      float("nan") if feats.sigma is None else float(feats.sigma[kp] * z[kp]))
        if c.fuse_neighbours and c.use_local_map and len(self.map) > 1:
            self.fuse_neighbours(kf)
        rec.keyframe = True
        if c.cull_landmarks and c.use_local_map:  # no BA in flight here: the worker's problem names landmarks
            self.map.cull_landmarks(kf.id)
        if c.cull_keyframes and c.use_local_map:  # (nor keyframes)
            self.cull_keyframes(kf)
        if self.system.loop is not None:
            self.system.apply_loop(self.system.loop.on_keyframe(self.map, kf), rec)
        if c.use_ba and len(self.map) >= 2:
            from advslam.slam.ba import apply, build_problem, solve

            t = time.perf_counter()
            problem = build_problem(self.map, self.camera, window=c.ba_window, max_iterations=c.ba_iterations,
                                    max_landmarks=c.ba_max_landmarks, min_covisible=c.ba_min_covisible)
            if problem is not None and self.ba is not None:
                self.ba.submit(problem)
                self.ba_frame = len(self.system.records)
            elif problem is not None:
                rec.work += apply(self.map, self.camera, problem, solve(problem)).iterations
            rec.t_ba += time.perf_counter() - t
        self.tracking.ref = kf
        if rec.pose is not None:
            self.tracking.set_pose(rec, kf, kf.T_wc.copy())
        return kf

    def cull_keyframes(self, kf: Keyframe) -> int:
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
        keep = {0, kf.id} | set(getattr(self.system.loop, "protected", lambda: ())())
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
            self.reparent(old, self.map.keyframe(parent))
            if hasattr(self.system.loop, "remove"):
                self.system.loop.remove(kid)
            culled += 1
        return culled

    def reparent(self, old: Keyframe, parent: Keyframe) -> None:
        M = np.linalg.inv(parent.T_wc) @ old.T_wc
        for rec in self.system.records:
            if rec.ref_keyframe == old.id:
                rec.ref_keyframe, rec.rel_pose = parent.id, M @ rec.rel_pose
        if self.tracking.ref is old:
            self.tracking.ref = parent

    def fuse(self, kf: Keyframe) -> int:
        """Map-point fusion before a new keyframe creates landmarks (ORB-SLAM2's Fuse, into the new keyframe):
        the local map's landmarks that tracking did not match become observations of the keyframe's free
        keypoints instead of duplicate landmarks (:meth:`fuse_into`). Returns how many."""
        ids, P, D, S = self.tracking.local_map(self.tracking.ref, self.tracking.tracked)
        return self.fuse_into(kf, ids, P, D, S, self.tracking.max_distance(kf.features))

    def fuse_neighbours(self, kf: Keyframe) -> int:
        """The forward half of ORB-SLAM2's ``LocalMapping::SearchInNeighbors``, once the new keyframe's landmarks
        exist: they are fused into its ``fuse_neighbours`` most covisible keyframes and the 5 best neighbours
        of each (ORB-SLAM2's 10 and 5 for RGB-D), so a point an older keyframe saw but had no landmark for
        (its keypoint past ``kf_max_new_landmarks``, or its landmark culled) links the two. With binary
        descriptors the match must be within ORB-SLAM2's fusion distance (``fuse_max_hamming``, its TH_LOW).
        Not carried over, both measured (issue 10's notes): the backward half (the neighbours' landmarks
        into the new keyframe) changes nothing after :meth:`fuse`, which already searched the wider local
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
        max_distance = self.tracking.max_distance(kf.features)
        if kf.features.binary:
            max_distance = min(max_distance, float(c.fuse_max_hamming))
        fused = 0
        for kid in targets:
            ids, P, D, S = self.map.local_landmarks([kf])
            fused += self.fuse_into(self.map.keyframe(kid), ids, P, D, S, max_distance)
        return fused

    def fuse_into(self, kf: Keyframe, ids, P, D, S, max_distance: float) -> int:
        """ORB-SLAM2's ``ORBmatcher::Fuse`` of the landmarks ``(ids, P, D, S)`` into ``kf``'s free keypoints:
        each landmark ``kf`` does not observe yet is searched around its projection (3 px, ORB-SLAM2's
        radius) among the free keypoints with depth, and a match whose stereo reprojection error passes the
        chi-square gate becomes an observation instead of a duplicate landmark. Returns how many."""
        from advslam.slam.ba import BF
        from advslam.slam.geometry import project
        from advslam.slam.pose_optimization import CHI2_STEREO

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

    def collect_ba(self, rec: FrameRecord) -> bool:
        """Wait for the background BA and apply it; its time and iterations count to ``rec``."""
        t = time.perf_counter()
        stats = self.ba.collect()
        rec.t_ba += time.perf_counter() - t
        if stats is not None:
            rec.work += stats.iterations
        return stats is not None
