"""Tracking, ORB-SLAM2's ``Tracking``: each frame's pose against the map, and the LOST decision.

Per frame (profile ``full``/``orbslam2``, :mod:`advslam.slam.profiles`): predict the pose with a
constant-velocity motion model, project the landmarks of the local map (the keyframes that observe what the
last frame tracked and their best covisible neighbours) into it, match each to the keypoints within a search
radius (:mod:`advslam.slam.search`), optimise the pose alone (robust, Huber; :mod:`advslam.slam.pose_optimization`);
when that finds too little, fall back to matching the reference keyframe's descriptors with PnP-RANSAC; then
search the local map again from the pose found, in a tighter radius, and optimise once more.
``n_motion_inliers`` / ``n_ref_inliers`` / ``n_inliers`` in ``frames.csv`` are the inliers of each stage.
In ``full``, dense RGB-D odometry (Open3D, hybrid) against the reference keyframe refines the feature pose.
The state machine (:mod:`advslam.slam.state`) decides TRACKED / LOST and which estimate to keep: too few
inliers, a pose far from the motion model's prediction or a high reprojection error are LOST. While LOST,
every frame is matched against the whole keyframe database until one gives enough inliers (relocalisation).
A tracked frame that needs a keyframe is handed to :mod:`advslam.slam.local_mapping`. Profile ``vo`` tracks
frame-to-keyframe with PnP-RANSAC and never relocalises. Non-keyframes store their pose relative to their
reference keyframe, so the final trajectory follows the keyframes' refinement. The first frame defines the
world (identity).

Departures from ORB-SLAM2: the motion model's velocity is a rate per second (TUM's frame intervals vary), and
it also gives the rolling shutter's rate (:mod:`advslam.slam.shutter`); when the motion model ends weak, the
reference keyframe gets a second opinion (ORB-SLAM2 tries it only when the motion model fails); the dense
odometry and the LOST rules of :mod:`advslam.slam.state` have no ORB-SLAM2 counterpart.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from advslam.slam.features import Features
from advslam.slam.geometry import pose_delta, solve_pnp
from advslam.slam.map import Keyframe
from advslam.slam.matching import match_descriptors
from advslam.slam.pose_optimization import optimize_pose
from advslam.slam.records import FrameRecord
from advslam.slam.search import KeypointIndex, max_descriptor_distance, search_by_projection
from advslam.slam.state import MAP_INITIALISED, Evidence, PoseSource, TrackingState, TrackingStateMachine

logger = logging.getLogger(__name__)


def depth_message(rec: FrameRecord, config) -> str:
    """Why a frame's depth is too sparse to start the map or add a keyframe."""
    return (f"only {rec.valid_depth_pct:.1f}% of pixels have valid depth "
            f"(< {100 * config.min_valid_depth:.0f}%)")


class Tracking:
    """The per-frame pose and LOST decision of a :class:`~advslam.slam.system.Slam`, whose map, records,
    camera and odometry it shares; a keyframe it asks for is made by the system's local mapping."""

    def __init__(self, system):
        self.system = system
        c = self.config = system.config
        self.camera, self.map, self.records, self.odometry = system.camera, system.map, system.records, system.odometry
        self.mapping = None  # the system's LocalMapping, set once it exists
        self.machine = TrackingStateMachine(c.min_inliers, c.weak_inliers, c.agree_dt, c.agree_dr,
                                            reloc_inliers=c.reloc_inliers, max_motion_dt=c.max_motion_dt,
                                            max_motion_dr=c.max_motion_dr, max_rmse_px=c.max_rmse_px)
        self.ref: Keyframe | None = None  # the reference keyframe
        self.tracked: frozenset | None = None  # the landmarks the last tracked frame matched (None: lost)
        self._reloc_at: int | None = None  # record count at the last relocalisation
        self._velocity: np.ndarray | None = None  # the predicted motion to the frame being tracked
        self._rate = None  # (rotation vector, translation) per second, as last tracked; None: no motion model
        self.shutter_rate = None  # the rolling shutter's rate (rad/s) for the next frame; None: as recorded
        self._last_tracked: list[int] = []  # record indices of the last two tracked frames
        self._local_cache: tuple | None = None  # (key, ids, positions, descriptors, scales) of the local map

    def track(self, frame, rec: FrameRecord, feats: Features, uv, z, has_depth: bool) -> None:
        """Fill ``rec`` for ``frame``: start the map, relocalise while LOST, or track (ORB-SLAM2's ``Track``)."""
        if self.records:
            self.predict_for(rec.timestamp)
        if self.ref is None:
            self.initialize(frame, rec, feats, uv, z, has_depth)
        elif self.machine.state is TrackingState.LOST and self.config.use_relocalization:
            self.relocalize(frame, rec, feats, uv, z, has_depth)
        else:  # tracking; and in a profile without relocalisation, resuming against the last keyframe
            self.track_frame(frame, rec, feats, uv, z, has_depth)

    def append(self, rec: FrameRecord) -> None:
        """Record ``rec`` as the last frame: the motion model's rate and the last tracked frames follow it."""
        self.records.append(rec)
        self.set_velocity(rec)
        if rec.tracked:
            self._last_tracked = (self._last_tracked + [len(self.records) - 1])[-2:]

    def match(self, d0: np.ndarray, d1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        return match_descriptors(d0, d1, ratio=c.ratio, min_similarity=c.min_similarity,
                                 max_hamming=c.max_hamming)

    def world_pose(self, rec: FrameRecord) -> np.ndarray:
        """A tracked record's current pose: its keyframe's (refined) pose times its relative pose."""
        return self.map.keyframe(rec.ref_keyframe).T_wc @ rec.rel_pose

    def motion_model(self) -> tuple[np.ndarray, bool]:
        """``(pose, has_velocity)``: ORB-SLAM2's constant-velocity prediction, the last frame's current pose
        times the last inter-frame motion scaled to this frame's interval (:meth:`set_velocity`), when the
        last two frames were tracked (and the last was no relocalisation); else the last tracked pose."""
        last = self.world_pose(self.records[self._last_tracked[-1]])
        if self._velocity is not None and self._last_tracked[-1] == len(self.records) - 1:
            return last @ self._velocity, True
        return last, False

    def set_velocity(self, rec: FrameRecord) -> None:
        """The motion since the previous record as tracked, per second (rotation vector, translation): TUM's
        frame intervals vary by +-20 %, which at fr1_rpy's 3 deg a frame is a degree of prediction error.

        The rate is frozen here, as ORB-SLAM2's ``mVelocity`` is at the end of a frame, while the prediction
        starts from the last frame's pose as it is when the next frame comes (:meth:`motion_model`, its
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
        self.shutter_rate = None
        if self._rate is not None and self.camera.readout_s:
            # The rolling shutter's rate over the last two intervals when the frame before tracked too: a pose's
            # error enters a rate as error / baseline, and a wrong rate shears the next frame and every landmark
            # it creates (measured on the fr1_rpy head, xfeat/full: with the one-interval rate the run fell
            # into a wrong pose in the fast stretch at some readouts and not at others).
            first = self.records[-3] if len(self.records) >= 3 else None
            if first is not None and first.tracked and not prev.relocalized and prev.timestamp > first.timestamp:
                R = self.world_pose(first)[:3, :3].T @ self.world_pose(rec)[:3, :3]
                self.shutter_rate = Rotation.from_matrix(R).as_rotvec() / (rec.timestamp - first.timestamp)
            else:
                self.shutter_rate = self._rate[0]

    def predict_for(self, timestamp: float) -> None:
        """Scale the velocity to the interval up to the new frame (``_velocity``, used by :meth:`motion_model`)."""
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

    def initialize(self, frame, rec, feats, uv, z, has_depth) -> None:
        n_depth = int((z > 0).sum())
        if not has_depth or n_depth < self.config.min_init_points:
            why = depth_message(rec, self.config) if not has_depth else \
                f"{n_depth} keypoints with depth (< {self.config.min_init_points}) to start the map"
            d = self.machine.commit(TrackingState.LOST, PoseSource.NONE, why)
            self.fill_decision(rec, d)
            return
        T = np.eye(4)
        kf = self.mapping.insert_keyframe(frame, rec, feats, uv, z, T, {}, self.system.odo_image)
        d = self.machine.commit(TrackingState.TRACKED, PoseSource.PNP, MAP_INITIALISED)
        self.fill_decision(rec, d)
        self.set_pose(rec, kf, T)
        rec.keyframe = True
        logger.debug("initialised the map at frame %d with %d landmarks", frame.index, len(self.map.landmarks))

    def fill_decision(self, rec: FrameRecord, d) -> None:
        rec.state = d.state.value
        rec.pose_source = d.source.value
        rec.frames_since_lost = d.frames_since_lost
        rec.reason = d.reason

    def set_pose(self, rec: FrameRecord, kf: Keyframe, T_wc: np.ndarray) -> None:
        rec.pose = T_wc
        rec.ref_keyframe = kf.id
        rec.rel_pose = np.linalg.inv(kf.T_wc) @ T_wc

    def pnp_against(self, feats: Features, uv: np.ndarray, ids: np.ndarray, P: np.ndarray, D: np.ndarray, rec):
        t = time.perf_counter()
        i_cur, i_lm = self.match(feats.descriptors, D)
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

    def refine(self, rec, src, kf: Keyframe, T_init: np.ndarray):
        """Odometry against ``kf`` from ``T_init``: (ok, T_wc)."""
        t = time.perf_counter()
        r = self.odometry.refine(src, kf.odo_image, np.linalg.inv(kf.T_wc) @ T_init)
        rec.t_odometry += time.perf_counter() - t
        rec.work += self.odometry.work
        rec.odom_fitness = r.fitness
        return r.ok, kf.T_wc @ r.T_target_source

    def local_map(self, ref: Keyframe, tracked: frozenset | None = None):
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

    def max_distance(self, feats: Features) -> float:
        c = self.config
        return max_descriptor_distance(feats.binary, c.max_hamming, c.min_similarity)

    def guided(self, rec, T: np.ndarray, ids, P, D, S, feats, uv, z, index: KeypointIndex, radius: float):
        """Search the map points ``(ids, P, D)`` around their projection into ``T`` among the frame's keypoints
        (``index``, over ``uv``) and optimise the pose on the matches: ``(fit, matches {keypoint: landmark
        id})``, fit None when too few matched."""
        c = self.config
        t = time.perf_counter()
        i_kp, i_lm, _ = search_by_projection(self.camera, T, P, D, index, feats.descriptors, radius,
                                             c.ratio, self.max_distance(feats), S)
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

    def track_local_map(self, rec, feats, uv, z, T_pred: np.ndarray, radius_last: float, strong: int):
        """ORB-SLAM2's tracking: motion model (guided search of the local map around ``T_pred``), then the
        local map again from the pose found, in ``radius_last``, unless the motion model already succeeded at
        its first radius (its search was of the same local map). When that ends below ``strong`` inliers (the
        state machine's bar), the reference keyframe (descriptor matching + PnP-RANSAC, then the local map)
        gets its chance too (ORB-SLAM2 tries it only when the motion model fails outright; a second opinion
        costs one RANSAC on the rare weak frame), and the stage with more inliers wins. ``(T_wc, matches,
        fit)``; T_wc None when no stage found a pose."""
        c = self.config
        ids, P, D, S = self.local_map(self.ref, self.tracked)
        index = KeypointIndex(uv, feats.sigma, feats.pyramid)

        def n(f):
            return 0 if f is None else len(f.inliers)

        fit, matches = self.guided(rec, T_pred, ids, P, D, S, feats, uv, z, index, c.search_radius_px)
        first_ok = n(fit) >= c.min_motion_matches
        if not first_ok:
            fit2, m2 = self.guided(rec, T_pred, ids, P, D, S, feats, uv, z, index, 2 * c.search_radius_px)
            if n(fit2) > n(fit):
                fit, matches = fit2, m2
        rec.n_motion_inliers = n(fit)
        if n(fit) < c.min_motion_inliers:
            fit, matches = None, {}
        elif not first_ok:
            fit2, m2 = self.guided(rec, fit.T_wc, ids, P, D, S, feats, uv, z, index, radius_last)
            if n(fit2) >= n(fit):
                fit, matches = fit2, m2
        if n(fit) < strong:
            rids, rP, rD, _ = self.map.local_landmarks([self.ref])
            pnp, m = self.pnp_against(feats, uv, rids, rP, rD, rec)
            rec.n_ref_inliers = len(m)
            if pnp.ok:
                fit2, m2 = self.guided(rec, pnp.T_wc, ids, P, D, S, feats, uv, z, index, radius_last)
                if n(fit2) > n(fit):
                    fit, matches = fit2, m2
        if fit is None:
            return None, {}, None
        self.count_visible(ids, P, fit.T_wc, matches)
        return fit.T_wc, matches, fit

    def count_visible(self, ids, P, T_wc, matches) -> None:
        """ORB-SLAM2's per-landmark statistics for culling: predicted visible in a tracked frame, found there."""
        from advslam.slam.geometry import project

        uv, zc = project(self.camera, T_wc, P)
        vis = (zc > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < self.camera.width) & (uv[:, 1] >= 0) \
            & (uv[:, 1] < self.camera.height)
        for lid in ids[vis]:
            self.map.landmarks[int(lid)].visible += 1
        for lid in matches.values():
            self.map.landmarks[lid].found += 1

    def track_frame(self, frame, rec, feats, uv, z, has_depth) -> None:
        c = self.config
        ref = self.ref
        T_feat, matches, fit = None, {}, None
        T_pred, has_velocity = self.motion_model()
        recently = self._reloc_at is not None and len(self.records) - self._reloc_at <= c.reloc_frames
        if c.use_pnp and c.use_local_map:
            T_feat, matches, fit = self.track_local_map(rec, feats, uv, z, T_pred,
                                                         c.reloc_radius_px if recently else c.local_radius_px,
                                                         c.reloc_inliers if recently else c.min_inliers)
            if fit is not None:
                rec.rmse_px = fit.rmse_px
        elif c.use_pnp:  # frame-to-keyframe (vo): the reference keyframe's landmarks
            ids, P, D, _ = self.map.local_landmarks([ref])
            pnp, matches = self.pnp_against(feats, uv, ids, P, D, rec)
            rec.n_ref_inliers = len(matches)
            T_feat = pnp.T_wc if pnp.ok else None
        n_inl = len(matches)
        rec.n_inliers = n_inl
        if T_feat is not None and has_velocity:
            rec.motion_dt, rec.motion_dr = pose_delta(T_pred, T_feat)
        src = self.system.odo_image if has_depth else None  # None too without odometry
        odom_ok, T_odo = None, None
        if src is not None:
            odom_ok, T_odo = self.refine(rec, src, ref, T_feat if T_feat is not None else T_pred)
        dt = dr = float("inf")
        if T_feat is not None and odom_ok:
            dt, dr = pose_delta(T_feat, T_odo)
        d = self.machine.update(Evidence(n_inl, c.use_pnp, odom_ok, dt, dr, motion_dt=rec.motion_dt,
                                         motion_dr=rec.motion_dr, rmse_px=rec.rmse_px,
                                         recently_relocalized=recently))
        self.fill_decision(rec, d)
        if d.state is TrackingState.LOST:
            self.tracked = None
            return
        T = T_odo if d.source is PoseSource.ODOMETRY else T_feat
        self.set_pose(rec, ref, T)
        self.tracked = frozenset(matches.values()) or None
        if has_depth and self.mapping.need_keyframe(ref, T, matches):
            self.mapping.insert_keyframe(frame, rec, feats, uv, z, T, matches, self.system.odo_image)

    def relocalize(self, frame, rec, feats, uv, z, has_depth) -> None:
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
                lids, lP, lD, lS = self.local_map(kf)
                fit, matches = self.guided(rec, pnp.T_wc, lids, lP, lD, lS, feats, uv, z,
                                            KeypointIndex(uv, feats.sigma, feats.pyramid), c.reloc_radius_px)
                if fit is not None:
                    T, rec.rmse_px = fit.T_wc, fit.rmse_px
                    self.count_visible(lids, lP, T, matches)
            else:
                T = pnp.T_wc
        rec.n_inliers = len(matches) if T is not None else 0
        # ORB-SLAM2's bar. An agreeing dense odometry is no second opinion here: started at the candidate pose,
        # it stays near it wherever the views overlap a little (a fr1_rpy frame relocalised 80 deg off that way).
        source, agree = PoseSource.PNP, False
        if T is not None and rec.n_inliers >= c.min_inliers and self.odometry is not None and has_depth:
            ok, T_odo = self.refine(rec, self.system.odo_image, kf, T)
            agree = ok and self.machine.agree(Evidence(rec.n_inliers, True, ok, *pose_delta(T, T_odo)))
            if agree:
                T, source = T_odo, PoseSource.ODOMETRY
        if T is None or rec.n_inliers < c.reloc_inliers:
            d = self.machine.commit(TrackingState.LOST, PoseSource.NONE,
                                    f"relocalization: best keyframe gave {rec.n_inliers} inliers "
                                    f"(< {c.reloc_inliers})" if len(feats) else "no features")
            self.fill_decision(rec, d)
            return
        d = self.machine.commit(TrackingState.TRACKED, source, f"relocalized on keyframe {kf.id} "
                                f"(frame {kf.frame_index}) with {len(matches)} inliers")
        self.fill_decision(rec, d)
        rec.relocalized = True
        self._reloc_at = len(self.records)
        self.ref = kf
        self.set_pose(rec, kf, T)
        self.tracked = frozenset(matches.values()) or None
