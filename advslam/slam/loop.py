"""Loop closure, ORB-SLAM2's way: place recognition, geometric verification, pose-graph correction.

The tracker calls :meth:`LoopCloser.add` with each new keyframe (after it is in the map, with its landmark
observations) and, when that returns a :class:`LoopCandidate`, :meth:`LoopCloser.close` to compute the
:class:`LoopCorrection` and :func:`apply_correction` to write it into the map::

    closer = LoopCloser(features="xfeat", camera=camera)
    cand = closer.add(kf, smap)                    # None, or a verified loop
    if cand is not None:
        corr = closer.close(smap, cand)            # None if the pose graph refuses it; the map is untouched
        if corr is not None:
            apply_correction(smap, corr)           # poses, landmark moves, fusions; bumps smap.version
    closer.stats, closer.log                       # counters and one dict per accepted closure

To solve beside tracking, split ``close`` into ``plan = closer.plan_close(smap, cand)`` (copies the graph
out; ``plan.problem`` is picklable), :func:`advslam.slam.posegraph.solve_pose_graph` (anywhere) and
``closer.finish_close(smap, plan, solution)`` (at a fixed frame; it applies the graph's motion to the
keyframes' poses as they are then, and moves keyframes inserted meanwhile with the query). The tracker's
hook, :meth:`LoopCloser.on_keyframe`, does this with ``background=True``: the pose graph is solved in a worker
process while tracking goes on and its correction lands at the next keyframe.

It depends only on ``Map.keyframes`` / ``Map.landmarks`` (``position``, ``observations``), ``Map.observe`` /
``remove_observation`` / ``neighbours`` / ``version``, and the keyframes' ``id``, ``frame_index``, ``T_wc``,
``features.descriptors``, ``uv``, ``z`` and ``landmark_ids``. Keyframe ids need not be list positions.

1. **Recognition** (:meth:`LoopCloser.detect`): each keyframe's TF-IDF bag of words
   (:mod:`advslam.slam.vocabulary`) goes into an inverted-index database. Candidates are ORB-SLAM2's
   (``LoopClosing::DetectLoop``, ``KeyFrameDatabase::DetectLoopCandidates``): nothing until ``min_gap``
   keyframes are in the database (and since the last loop); keyframes that share words with the query but
   are neither its covisible neighbours nor among the last ``recent`` keyframes, with at least 80 % of the
   best candidate's common words and an L1 score at least the lowest score of the query's covisible
   neighbours; each is credited with its own covisible neighbours' scores and the groups within 75 % of the
   best group survive (their best keyframe stands for them). A candidate is kept only when its group (it and
   its neighbours) overlaps a candidate group of the previous keyframe for ``consistency`` keyframes in a row.
2. **Geometric verification** (:meth:`LoopCloser.verify`): the candidate keyframe's landmarks (3D, world) are
   matched by descriptor to the query keyframe's keypoints with depth (3D, camera); a 3D-3D RANSAC over
   3-point rigid (Kabsch) fits finds the query's pose in the old map; the loop group's landmarks (the
   candidate and its covisible neighbours) are then matched and kept where that pose explains them in 3D
   (``max_dist_m``) and in the image (``reproj_px``); the pose is refitted on them and refined by
   Levenberg-Marquardt on the reprojection error (OpenCV), and the loop is accepted with at least
   ``min_inliers`` (ORB-SLAM2: 40). The RANSAC (:func:`advslam.slam.geometry.ransac_rigid`) is written by
   hand around a batched SVD rather than Open3D's ``registration_ransac_based_on_correspondence``: Open3D
   samples in parallel threads, so its result depends on the thread schedule, and a run must be
   bit-reproducible. Last, the correction must be drift odometry
   could have accumulated (``max_drift_ratio`` of the path between the two keyframes): a perfectly tiled
   texture verifies at a shift of one period, which nothing else can tell from a true revisit.
3. **Correction** (:meth:`LoopCloser.close`): the essential graph (:mod:`advslam.slam.posegraph`) with every
   accepted loop edge is optimised holding the loop's old keyframe fixed, started from the loop's correction
   spread along the loop; a loop edge the optimised graph still contradicts is dropped. Each landmark moves
   with its reference keyframe (:meth:`Map.move_keyframes`) and the query's landmarks matched to the loop
   group's are fused into them. ORB-SLAM2 also fuses the loop group's points into the query's covisible
   neighbours by projection; here only the query keyframe's matches are fused (the local-map tracking fuses
   the rest).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import gtsam
import numpy as np

from advslam.errors import SlamError
from advslam.slam.geometry import backproject, kabsch, pose_delta, project, ransac_rigid, transform
from advslam.slam.loophook import LoopCorrection as HookCorrection
from advslam.slam.loophook import apply_correction as hook_apply
from advslam.slam.matching import match_descriptors
from advslam.slam.posegraph import (PoseGraphProblem, PoseGraphSolution, orthonormal, build_pose_graph,
                                    covisibility, solve_pose_graph)
from advslam.slam.vocabulary import BowVector, Vocabulary, l1_score, load_vocabulary

logger = logging.getLogger(__name__)


@dataclass
class LoopCandidate:
    """A verified loop: the query keyframe seen again in the old keyframe ``match_id``."""

    query_id: int
    match_id: int
    query_frame: int  #: frame index of the query keyframe
    match_frame: int
    score: float  #: L1 bag-of-words score query/match
    min_score: float  #: the lowest score of the query's covisible neighbours (the acceptance floor)
    T_wc: np.ndarray  #: the query keyframe's pose in the old map (what the loop says it is)
    T_match_query: np.ndarray  #: the loop edge: the query's pose relative to the match keyframe
    n_inliers: int
    rmse_m: float  #: 3D residual RMS over the inliers
    #: (k, 2) query keypoint index, loop-group landmark id of each inlier
    matches: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2), np.int64))


@dataclass
class LoopCorrection:
    """What closing a loop changes, computed without touching the map (:func:`apply_correction` writes it)."""

    candidate: LoopCandidate
    poses: dict[int, np.ndarray]  #: keyframe id -> new T_wc (every keyframe of the graph)
    landmarks: dict[int, np.ndarray]  #: landmark id -> new world position
    #: query-group landmark id -> loop-group landmark id that replaces it (duplicates of one point)
    fusions: dict[int, int]
    #: (landmark id, keyframe id, keypoint) observations to add: query keypoints that had no landmark
    observations: list[tuple[int, int, int]]
    iterations: int
    error_before: float
    error_after: float
    max_shift_m: float  #: largest keyframe translation the correction applies

    def to_hook(self) -> HookCorrection:
        """The same correction in the tracker's terms (:class:`advslam.slam.loophook.LoopCorrection`)."""
        c = self.candidate
        return HookCorrection(keyframe_poses=self.poses, landmark_positions=self.landmarks,
                              merges=[(new, old) for old, new in self.fusions.items()],
                              observations=list(self.observations),
                              reason=f"loop keyframe {c.query_id} -> {c.match_id} (frames {c.query_frame} -> "
                                     f"{c.match_frame}), {c.n_inliers} inliers, moved <= {self.max_shift_m:.3f} m")


@dataclass
class ClosePlan:
    """A loop's pose graph, ready to solve (anywhere), and the map state it was built from."""

    candidate: LoopCandidate
    problem: PoseGraphProblem
    before: dict[int, np.ndarray]  #: keyframe id -> T_wc when planned
    loops: list[tuple[int, int, np.ndarray]]  #: every loop edge, this one last


@dataclass
class LoopStats:
    queries: int = 0
    bow_candidates: int = 0  #: candidates passing the score rule (summed over queries)
    consistent: int = 0  #: candidates that were consistent for ``consistency`` keyframes
    rejected_geometry: int = 0  #: consistent candidates geometric verification refused
    rejected_drift: int = 0  #: verified loops whose correction exceeds what odometry could have drifted
    rejected_graph: int = 0  #: loops the rest of the pose graph contradicted
    accepted: int = 0


def apply_correction(smap, corr: LoopCorrection) -> int:
    """Write a :class:`LoopCorrection` into the map (keyframe poses, landmark positions, fusions, new
    observations) through the tracker's one write path, :func:`advslam.slam.loophook.apply_correction`."""
    return hook_apply(smap, corr.to_hook())


class LoopCloser:
    """Keyframe database, loop detection and correction; see the module docstring for the rules.

    ``vocabulary``: a :class:`Vocabulary`, a path to one, or None for the one shipped for ``features``
    (a front end without one raises :class:`SlamError` saying how to train it).
    """

    def __init__(self, features: str, camera, vocabulary: Vocabulary | str | Path | None = None, *,
                 min_inliers: int = 40, min_matches: int = 20, recent: int = 10, min_gap: int = 10,
                 covisible_min: int = 15, consistency: int = 3, max_dist_m: float = 0.05, reproj_px: float = 4.0,
                 ransac_iterations: int = 300, ratio: float = 0.9, min_similarity: float = 0.8,
                 max_hamming: int = 64, essential_min_covisible: int = 100, max_drift_ratio: float | None = 0.3,
                 max_drift_m: float = 0.1, max_drift_deg: float = 5.0, max_loop_residual_m: float = 0.05,
                 max_loop_residual_deg: float = 3.0, seed: int = 0, pose_graph: dict | None = None,
                 global_ba: bool = False, background: bool = False):
        self.features, self.camera = features, camera
        self.vocab = vocabulary if isinstance(vocabulary, Vocabulary) else load_vocabulary(features, vocabulary)
        self.min_inliers, self.min_matches = int(min_inliers), int(min_matches)
        self.recent, self.min_gap, self.covisible_min = int(recent), int(min_gap), int(covisible_min)
        self.consistency = int(consistency)
        self.max_dist_m, self.reproj_px = float(max_dist_m), float(reproj_px)
        self.ransac_iterations, self.seed = int(ransac_iterations), int(seed)
        self._match_kw = dict(ratio=ratio, min_similarity=min_similarity, max_hamming=max_hamming)
        self.essential_min_covisible = int(essential_min_covisible)
        self.pose_graph = dict(pose_graph or {})
        self.max_drift_ratio, self.max_drift_m, self.max_drift_deg = max_drift_ratio, max_drift_m, max_drift_deg
        self.max_loop_residual = (float(max_loop_residual_m), float(max_loop_residual_deg))
        self.bows: dict[int, BowVector] = {}
        self._inverted: dict[int, list[int]] = {}
        self._order: list[int] = []  # keyframe ids in insertion order
        self._groups: list[tuple[frozenset[int], int]] = []  # previous query's candidate groups, consistency
        self._n_inserted = 0  # keyframes ever inserted (culled ones included: the gap counts keyframe ids)
        #: keyframe id -> (m, deg) travelled from the first keyframe, summed at insertion over every keyframe
        #: inserted, so that keyframe culling does not shorten the path a loop's drift is measured against
        self._travel: dict[int, tuple[float, float]] = {}
        self._last: tuple[np.ndarray, float, float] | None = None  # the last inserted pose, (m, deg) there
        self._last_loop_at = -1  # insertion count at the last accepted loop
        self._min_score = float("nan")  # the last query's acceptance floor
        self.loops: list[tuple[int, int, np.ndarray]] = []  # accepted loop edges (match, query, T_match_query)
        self.stats = LoopStats()
        self.log: list[dict] = []
        self.global_ba = bool(global_ba)
        self.background = bool(background)
        self._pending: tuple | None = None  # (ClosePlan, ba.Ticket): a loop whose pose graph the worker solves

    # ------------------------------------------------------------------ database
    def _travelled(self, kf) -> tuple[float, float]:
        """(m, deg) travelled from the first keyframe to ``kf``, through every keyframe inserted before it."""
        if int(kf.id) in self._travel:
            return self._travel[int(kf.id)]
        if self._last is None:
            return 0.0, 0.0
        T, m, deg = self._last
        dt, dr = pose_delta(T, kf.T_wc)
        return m + dt, deg + dr

    def _insert(self, kf, bow: BowVector) -> None:
        kf_id = int(kf.id)
        self._travel[kf_id] = self._travelled(kf)
        self._last = (kf.T_wc.copy(), *self._travel[kf_id])
        self.bows[kf_id] = bow
        for w in bow.words:
            self._inverted.setdefault(int(w), []).append(kf_id)
        self._order.append(kf_id)
        self._n_inserted += 1

    def remove(self, kf_id: int) -> None:
        """Forget a culled keyframe."""
        bow = self.bows.pop(int(kf_id), None)
        if bow is None:
            return
        for w in bow.words:
            lst = self._inverted.get(int(w), [])
            if kf_id in lst:
                lst.remove(kf_id)
        self._order.remove(kf_id)

    def protected(self) -> set[int]:
        """Keyframes keyframe culling must keep: the ends of every accepted loop edge and of the loop in
        flight (ORB-SLAM2 never erases a keyframe with loop edges, nor one the loop thread is using)."""
        ids = {int(k) for a, b, _ in self.loops for k in (a, b)}
        if self._pending is not None:
            cand = self._pending[0].candidate
            ids |= {int(cand.query_id), int(cand.match_id)}
        return ids

    def score(self, a: int, b: int) -> float:
        return l1_score(self.bows[a], self.bows[b])

    # ------------------------------------------------------------------ per keyframe
    def add(self, kf, smap) -> LoopCandidate | None:
        """Put ``kf`` (already in ``smap``) into the database; a verified loop it closes, or None."""
        self._check(kf)
        bow = self.vocab.bow(kf.features.descriptors)
        cands = self.detect(kf, smap, bow)
        self._insert(kf, bow)
        best = None
        for c in cands:
            drift_refusals = self.stats.rejected_drift
            v = self.verify(kf, smap, c, bow)
            if v is None and self.stats.rejected_drift == drift_refusals:
                self.stats.rejected_geometry += 1
            elif best is None or v.n_inliers > best.n_inliers:
                best = v
        return best

    # ------------------------------------------------------------------ the tracker's hook (loophook)
    def on_keyframe(self, smap, kf) -> HookCorrection | None:
        """The tracker inserted ``kf``: land the loop solved since the previous keyframe, else detect and
        verify a loop and close it (in line, or with ``background`` by starting its pose-graph solve in a
        worker process). Either way a correction lands at a fixed keyframe whatever the machine's speed."""
        corr = self._collect(smap)
        if corr is not None:
            # The map is about to move under the loop's correction: no detection against the map before it
            # (``min_gap`` would refuse one so soon after a loop anyway); the keyframe still enters the
            # database.
            self._check(kf)
            self._insert(kf, self.vocab.bow(kf.features.descriptors))
            return corr.to_hook()
        cand = self.add(kf, smap)
        if cand is None:
            return None
        if not self.background:
            corr = self.close(smap, cand)
            return corr.to_hook() if corr is not None else None
        from advslam.slam.ba import Ticket

        plan = self.plan_close(smap, cand)
        self._pending = plan, Ticket.submit("loop", solve_pose_graph, plan.problem)
        return None

    def _collect(self, smap) -> LoopCorrection | None:
        """Wait for the pose graph in flight, if any, and its correction against the map as it is now."""
        if self._pending is None:
            return None
        (plan, ticket), self._pending = self._pending, None
        return self.finish_close(smap, plan, ticket.result())

    def finish(self, smap) -> HookCorrection | None:
        """The run ends: the loop still in flight lands. With ``global_ba``, after an accepted loop, a bundle
        adjustment over the whole map follows (ORB-SLAM2 runs one after each loop closure); it writes into
        the map itself, so the landing loop is applied here first and not returned. Off by default. It used
        to make every run worse (fr1_rpy head200, xfeat/full, seeds 0-2: 0.0287 / 0.0287 / 0.0285 -> 0.0404 /
        0.0404 / 0.0392 m, false-tracked 0 -> 2.0-2.5 %) because landmark culling had emptied the old
        keyframes (keyframe 0 kept 1 landmark, the first ten 3-103 each), leaving their poses nearly free: the
        BA moved them by 10-17 cm. Since the map keeps its points (ORB-SLAM2's culling of recent points only,
        every landmark in the windowed BA) the global BA moves keyframes by 2-3 cm, and on the same head,
        seed 0, xfeat/full goes 0.0287 -> 0.0284 m (false-tracked 0 -> 0) but orb/full 0.0300 -> 0.0316 m
        (false-tracked 0.5 -> 2.0 %): no consistent gain, so it stays off."""
        corr = self._collect(smap)
        if not (self.global_ba and self.stats.accepted):
            return corr.to_hook() if corr is not None else None
        from advslam.slam.posegraph import global_bundle_adjustment

        if corr is not None:
            apply_correction(smap, corr)
        global_bundle_adjustment(smap, self.camera)
        return None

    def _check(self, kf) -> None:
        d = kf.features.descriptors
        if (d.dtype == np.uint8) != self.vocab.binary or (len(d) and d.shape[1] != self.vocab.dim):
            raise SlamError(f"keyframe {kf.id}: {d.dtype} x {d.shape[1:]} descriptors do not fit the "
                            f"{self.vocab.features!r} vocabulary; make the LoopCloser with the tracker's front end")

    def detect(self, kf, smap, bow: BowVector | None = None) -> list[int]:
        """Consistent loop candidates of ``kf`` (keyframe ids, best first); updates the consistency state."""
        self.stats.queries += 1
        bow = self.vocab.bow(kf.features.descriptors) if bow is None else bow
        kfs = {int(k.id): k for k in smap.keyframes}
        if self._n_inserted < self.min_gap or (self._last_loop_at >= 0
                                               and self._n_inserted - self._last_loop_at < self.min_gap):
            self._groups = []
            return []
        connected = smap.neighbours(kf, self.covisible_min, fallback=False)
        known = [k for k in sorted(connected) if k in self.bows]
        if not known:  # nothing to set the floor with: ORB-SLAM2's floor stays at 1, nothing passes
            self._groups = []
            return []
        min_score = min(l1_score(bow, self.bows[k]) for k in known)
        # the last ``recent`` keyframe ids (not the last ``recent`` left in the database: culling thins those)
        excluded = set(connected) | {k for k in self._order if k > kf.id - self.recent} | {int(kf.id)}
        common: dict[int, int] = {}
        for w in bow.words:
            for k in self._inverted.get(int(w), ()):
                if k not in excluded and k in kfs:
                    common[k] = common.get(k, 0) + 1
        if not common:
            self._groups = []
            return []
        floor = 0.8 * max(common.values())
        scores = {k: l1_score(bow, self.bows[k]) for k, n in sorted(common.items()) if n >= floor}
        scores = {k: s for k, s in scores.items() if s >= min_score}
        self.stats.bow_candidates += len(scores)
        # Credit each candidate with its covisible neighbours that are candidates too (ORB-SLAM2's groups).
        groups = []
        for k, s in scores.items():
            nb = smap.neighbours(kfs[k], self.covisible_min, fallback=False)
            top = sorted(nb, key=lambda j: (-nb[j], j))[:10]
            acc, best_k, best_s = s, k, s
            for j in top:
                if j in scores:
                    acc += scores[j]
                    if scores[j] > best_s:
                        best_k, best_s = j, scores[j]
            groups.append((acc, best_k))
        if not groups:
            self._groups = []
            return []
        keep = 0.75 * max(a for a, _ in groups)
        reps = sorted({k for a, k in groups if a >= keep}, key=lambda k: (-scores[k], k))
        # Temporal consistency over consecutive keyframes (ORB-SLAM2's covisibility-consistency groups).
        current: list[tuple[frozenset[int], int]] = []
        used = [False] * len(self._groups)
        accepted = []
        for k in reps:
            group = frozenset([k, *smap.neighbours(kfs[k], self.covisible_min, fallback=False)])
            found = False
            for g, (prev, n) in enumerate(self._groups):
                if group & prev:
                    found = True
                    if not used[g]:
                        current.append((group, n + 1))
                        used[g] = True
                    if n + 1 >= self.consistency and k not in accepted:
                        accepted.append(k)
            if not found:
                current.append((group, 0))
        self._groups = current
        self.stats.consistent += len(accepted)
        self._min_score = float(min_score)
        return accepted

    # ------------------------------------------------------------------ verification
    def _group_landmarks(self, smap, kf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ids, positions and descriptors of the landmarks of ``kf`` and its covisible neighbours."""
        kfs = {int(k.id): k for k in smap.keyframes}
        near = smap.neighbours(kf, self.covisible_min, fallback=False)
        members = [kf] + [kfs[k] for k in sorted(near) if k in kfs]
        ids, desc = [], []
        seen = set()
        for m in members:
            for kp in np.flatnonzero(m.landmark_ids >= 0):
                lid = int(m.landmark_ids[kp])
                if lid in seen or lid not in smap.landmarks:
                    continue
                seen.add(lid)
                ids.append(lid)
                desc.append(m.features.descriptors[kp])
        if not ids:
            return np.zeros(0, np.int64), np.zeros((0, 3)), kf.features.descriptors[:0]
        return (np.array(ids, np.int64), np.stack([smap.landmarks[i].position for i in ids]), np.stack(desc))

    def verify(self, kf, smap, match_id: int, bow: BowVector | None = None) -> LoopCandidate | None:
        """Geometric verification of ``kf`` against keyframe ``match_id``; the verified loop or None."""
        kfs = {int(k.id): k for k in smap.keyframes}
        old = kfs.get(int(match_id))
        if old is None:
            return None
        q = np.flatnonzero(kf.z > 0)
        if len(q) < self.min_inliers:
            return None
        Xc = backproject(self.camera, kf.uv[q], kf.z[q])
        Dq = kf.features.descriptors[q]
        obs = np.flatnonzero(old.landmark_ids >= 0)
        obs = obs[[int(old.landmark_ids[i]) in smap.landmarks for i in obs]] if len(obs) else obs
        if len(obs) < self.min_matches:
            return None
        Pw = np.stack([smap.landmarks[int(old.landmark_ids[i])].position for i in obs])
        iq, im = match_descriptors(Dq, old.features.descriptors[obs], **self._match_kw)
        if len(iq) < self.min_matches:
            return None
        T, inl = ransac_rigid(Xc[iq], Pw[im], self.max_dist_m, self.ransac_iterations, self.seed)
        if T is None or len(inl) < self.min_matches:
            return None
        # The loop group's landmarks, kept where the RANSAC pose explains them in 3D and in the image.
        gid, gP, gD = self._group_landmarks(smap, old)
        jq, jg = match_descriptors(Dq, gD, **self._match_kw)
        for _ in range(2):  # refit once on the larger set
            err3 = np.linalg.norm(transform(T, Xc[jq]) - gP[jg], axis=1)
            uv, zc = project(self.camera, T, gP[jg])
            with np.errstate(invalid="ignore"):
                err2 = np.linalg.norm(uv - kf.uv[q[jq]], axis=1)
            good = (err3 < self.max_dist_m) & (zc > 0) & (err2 < self.reproj_px)
            if good.sum() < 3:
                return None
            T = kabsch(Xc[jq[good]], gP[jg[good]])
        # Reprojection refinement (Levenberg-Marquardt on the inliers, from the 3D fit): the keypoints' pixels
        # are more precise than their depth, whose noise grows with its square.
        T = self._refine_pnp(T, gP[jg[good]], kf.uv[q[jq[good]]])
        err3 = np.linalg.norm(transform(T, Xc[jq]) - gP[jg], axis=1)
        uv, zc = project(self.camera, T, gP[jg])
        with np.errstate(invalid="ignore"):
            good = (err3 < self.max_dist_m) & (zc > 0) & (np.linalg.norm(uv - kf.uv[q[jq]], axis=1) < self.reproj_px)
        n = int(good.sum())
        if n < self.min_inliers:
            logger.debug("loop %d -> %d refused: %d inliers (< %d)", kf.id, match_id, n, self.min_inliers)
            return None
        if not self._plausible_drift(smap, kf, old, T):
            self.stats.rejected_drift += 1
            return None
        rmse = float(np.sqrt(np.mean(np.square(transform(T, Xc[jq[good]]) - gP[jg[good]]).sum(axis=1))))
        bow = self.vocab.bow(kf.features.descriptors) if bow is None else bow
        return LoopCandidate(query_id=int(kf.id), match_id=int(match_id), query_frame=int(kf.frame_index),
                             match_frame=int(old.frame_index), score=l1_score(bow, self.bows[int(match_id)]),
                             min_score=self._min_score, T_wc=T, T_match_query=np.linalg.inv(old.T_wc) @ T,
                             n_inliers=n, rmse_m=rmse,
                             matches=np.column_stack([q[jq[good]], gid[jg[good]]]).astype(np.int64))

    def _plausible_drift(self, smap, kf, old, T_wc: np.ndarray) -> bool:
        """Whether the loop's correction of ``kf`` is drift odometry could have accumulated since ``old``:
        at most ``max_drift_ratio`` of the translation and rotation travelled between them (summed over every
        keyframe inserted in between, culled ones too, at the poses they were inserted with)
        (plus ``max_drift_m`` / ``max_drift_deg``). Perfectly repeated textures (a tiled wall) verify
        geometrically at a shift of one period; no appearance or 3D test can tell, only this can."""
        if self.max_drift_ratio is None:
            return True
        (m1, deg1), (m0, deg0) = self._travelled(kf), self._travelled(old)
        path_m, path_deg = m1 - m0, deg1 - deg0
        dt, dr = pose_delta(kf.T_wc, T_wc)
        ok = (dt <= self.max_drift_m + self.max_drift_ratio * path_m
              and dr <= self.max_drift_deg + self.max_drift_ratio * path_deg)
        if not ok:
            logger.info("loop %d -> %d refused: it would move the keyframe %.2f m / %.1f deg after %.2f m / "
                        "%.0f deg of travel (max_drift_ratio %.2f)", kf.id, old.id, dt, dr, path_m, path_deg,
                        self.max_drift_ratio)
        return ok

    def _refine_pnp(self, T_wc: np.ndarray, pts_w: np.ndarray, uv: np.ndarray) -> np.ndarray:
        T_cw = np.linalg.inv(T_wc)
        rvec, _ = cv2.Rodrigues(T_cw[:3, :3])
        obj = np.ascontiguousarray(pts_w, np.float64).reshape(-1, 1, 3)
        img = np.ascontiguousarray(uv, np.float64).reshape(-1, 1, 2)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, self.camera.K, None, rvec, T_cw[:3, 3].reshape(3, 1).copy())
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        return np.linalg.inv(out)

    # ------------------------------------------------------------------ correction
    def close(self, smap, cand: LoopCandidate) -> LoopCorrection | None:
        """The pose-graph correction of a verified loop (the map is not changed; see :func:`apply_correction`).

        None when the optimised graph still contradicts the loop edge (residual above ``max_loop_residual_m``
        / ``_deg``): the robust kernel gave up on it, so the loop is dropped rather than its landmarks fused.
        ``close`` is :meth:`plan_close`, :func:`~advslam.slam.posegraph.solve_pose_graph` and
        :meth:`finish_close`; call those three to run the solve elsewhere (it is picklable, like the BA's)."""
        plan = self.plan_close(smap, cand)
        return self.finish_close(smap, plan, solve_pose_graph(plan.problem))

    def plan_close(self, smap, cand: LoopCandidate) -> ClosePlan:
        """The pose graph of a verified loop, copied out of the map."""
        kfs = {int(k.id): k for k in smap.keyframes}
        if cand.query_id not in kfs or cand.match_id not in kfs:
            raise SlamError(f"loop {cand.query_id} -> {cand.match_id}: a keyframe is no longer in the map")
        query = kfs[cand.query_id]
        loops = self.loops + [(cand.match_id, cand.query_id, cand.T_match_query.copy())]
        # Start the optimiser near the answer: ORB-SLAM2 moves the query and its covisible neighbours rigidly
        # with the loop's correction C; we also spread C over the keyframes between the loop's ends (a share
        # exp(f log C) growing with f from the old keyframe to the query). Started from the rigid move alone,
        # the edge where moved meets unmoved keyframes carries the whole drift and Levenberg-Marquardt takes
        # many more iterations to spread it.
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(orthonormal(cand.T_wc @ np.linalg.inv(query.T_wc))))
        group = {cand.query_id, *smap.neighbours(query, self.covisible_min, fallback=False)}
        span = max(cand.query_id - cand.match_id, 1)
        initial = {}
        for k, kf in sorted(kfs.items()):
            f = 1.0 if k in group else min(max((k - cand.match_id) / span, 0.0), 1.0)
            if f > 0 and k != cand.match_id:
                initial[k] = gtsam.Pose3.Expmap(f * xi).matrix() @ kf.T_wc
        problem = build_pose_graph(smap, loops, fixed_kf=cand.match_id, initial=initial,
                                   min_covisible=self.essential_min_covisible, covis=covisibility(smap),
                                   **self.pose_graph)
        return ClosePlan(cand, problem, {k: kf.T_wc.copy() for k, kf in kfs.items()}, loops)

    def finish_close(self, smap, plan: ClosePlan, sol: PoseGraphSolution) -> LoopCorrection | None:
        """The correction from a solved plan, against the map as it is now: each keyframe gets the motion
        the graph gave it (applied to its current pose, so a BA that refined it meanwhile is kept), keyframes
        inserted since the plan move with the query, landmarks with their reference keyframe."""
        cand = plan.candidate
        kfs = {int(k.id): k for k in smap.keyframes}
        solved = {int(k): sol.poses[i] for i, k in enumerate(plan.problem.kf_ids)}
        res_m, res_deg = pose_delta(np.linalg.inv(solved[cand.match_id]) @ solved[cand.query_id],
                                    cand.T_match_query)
        if res_m > self.max_loop_residual[0] or res_deg > self.max_loop_residual[1]:
            logger.info("loop %d -> %d dropped: the pose graph leaves %.3f m / %.2f deg on the loop edge",
                        cand.query_id, cand.match_id, res_m, res_deg)
            self.stats.rejected_graph += 1
            self._groups = []
            return None
        self.loops = plan.loops
        motion = {k: T @ np.linalg.inv(plan.before[k]) for k, T in solved.items()}
        M_query = motion[cand.query_id]
        poses = {k: motion.get(k, M_query) @ kf.T_wc for k, kf in kfs.items()}
        poses[cand.match_id] = kfs[cand.match_id].T_wc.copy()  # the gauge, exactly
        # Landmarks move with their reference keyframe: the first (lowest-id) keyframe that observes them.
        landmarks = {}
        for lid, lm in smap.landmarks.items():
            ref = min((k for k in lm.observations if k in kfs), default=None)
            if ref is not None:
                M = motion.get(ref, M_query)
                landmarks[int(lid)] = M[:3, :3] @ lm.position + M[:3, 3]
        fusions, observations = {}, []
        query = kfs.get(cand.query_id)
        loop_ids = {int(l) for _, l in cand.matches}
        for kp, lid in cand.matches if query is not None else ():
            cur = int(query.landmark_ids[kp])
            if cur < 0:
                observations.append((int(lid), cand.query_id, int(kp)))
            elif cur != lid and cur not in loop_ids:
                fusions[cur] = int(lid)
        shift = max(pose_delta(kfs[k].T_wc, T)[0] for k, T in poses.items())
        corr = LoopCorrection(cand, poses, landmarks, fusions, observations, sol.iterations, sol.error_before,
                              sol.error_after, shift)
        self._last_loop_at = self._n_inserted
        self._groups = []
        self.stats.accepted += 1
        dt, dr = pose_delta(plan.before[cand.query_id], cand.T_wc)
        self.log.append({
            "query_kf": cand.query_id, "match_kf": cand.match_id, "query_frame": cand.query_frame,
            "match_frame": cand.match_frame, "score": round(cand.score, 4), "min_score": round(cand.min_score, 4),
            "inliers": cand.n_inliers, "rmse_m": round(cand.rmse_m, 4), "loop_correction_m": round(dt, 4),
            "loop_correction_deg": round(dr, 3), "max_keyframe_shift_m": round(shift, 4),
            "loop_residual_m": round(res_m, 4), "loop_residual_deg": round(res_deg, 3), "fusions": len(fusions),
            "pose_graph_iterations": sol.iterations})
        logger.info("loop closed: keyframe %d (frame %d) -> %d (frame %d), %d inliers, drift %.3f m / %.2f deg",
                    cand.query_id, cand.query_frame, cand.match_id, cand.match_frame, cand.n_inliers, dt, dr)
        return corr
