"""The map: keyframes (the relocalization database) and the 3D landmarks they observe.

The covisibility graph (two keyframes are neighbours with the weight of the landmarks they share) is kept up to
date by every change of an observation, as ORB-SLAM2's ``UpdateConnections`` keeps its keyframes' connections:
tracking ranks the neighbours of up to 80 keyframes every frame, and recounting them from the observations after
each edit cost more than the rest of the local map. A keyframe's ranking is recomputed only when its own
connections changed. :meth:`Map.covisible` still counts from the observations, in their first-seen order, for
callers whose results follow that order. Landmarks count how often tracking predicted them visible and how often
it found them, for ORB-SLAM2's culling (:meth:`Map.cull_landmarks`).
Keyframes are keyed by id (ids grow with insertion and are never reused), so a culled keyframe
(:meth:`Map.redundant_keyframe`, :meth:`Map.remove_keyframe`) leaves no gap that would shift the others.

ORB-SLAM2: ``Map``, ``KeyFrame`` and ``MapPoint``. Departs: landmark positions, descriptors and scales live in
one array store; a landmark's descriptor is that of its latest observation, not ORB-SLAM2's most distinctive
one (measured worse here: :mod:`advslam.slam.local_mapping`).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from advslam.slam.features import Features

logger = logging.getLogger(__name__)


@dataclass
class Keyframe:
    id: int
    frame_index: int
    timestamp: float
    T_wc: np.ndarray  #: refined by bundle adjustment
    features: Features
    uv: np.ndarray  #: (N, 2) undistorted keypoints
    z: np.ndarray  #: (N,) depth at each keypoint, 0 = none
    landmark_ids: np.ndarray  #: (N,) landmark of each keypoint, -1 = none
    odo_image: object = None  #: the odometry's prepared RGBD pyramid (finest level first)
    #: landmarks of this keyframe the first frame tracked against it matched (the keyframe-decision baseline)
    baseline_tracked: int | None = None

    def observed(self) -> np.ndarray:
        return np.flatnonzero(self.landmark_ids >= 0)


class LandmarkStore:
    """Every landmark's position, descriptor and scale, in arrays indexed by landmark id (ids are never reused),
    so a local map's rows are array gathers: built landmark by landmark from Python objects they cost ~2 ms a
    keyframe, thousands of landmarks a frame, and every BA landing made them all stale."""

    def __init__(self) -> None:
        self.P = np.zeros((0, 3))
        self.D: np.ndarray | None = None  # (capacity, descriptor size), the front end's dtype; set by the first
        self.S = np.zeros(0)

    def put(self, lid: int, position, descriptor, scale: float) -> None:
        if self.D is None:
            self.D = np.zeros((0, len(descriptor)), np.asarray(descriptor).dtype)
        if lid >= len(self.P):
            n = max(1024, 2 * (lid + 1))
            self.P, self.D, self.S = (np.concatenate([a, np.zeros((n - len(a), *a.shape[1:]), a.dtype)])
                                      for a in (self.P, self.D, self.S))
        self.P[lid], self.D[lid], self.S[lid] = position, descriptor, scale


@dataclass(eq=False)
class Landmark:
    """A map point. Its position, descriptor and scale live in the map's :class:`LandmarkStore` (read and set
    them here as attributes; reading gives a copy)."""

    id: int
    observations: dict[int, int] = field(default_factory=dict)  #: keyframe id -> keypoint index
    visible: int = 0  #: tracked frames into whose image it projected (local-map tracking)
    found: int = 0  #: of those, frames where it was an inlier of the pose
    created_kf: int = 0  #: the keyframe that created it
    store: LandmarkStore = field(default_factory=LandmarkStore, repr=False)

    @property
    def position(self) -> np.ndarray:
        """World (3,)."""
        return self.store.P[self.id].copy()

    @position.setter
    def position(self, value) -> None:
        self.store.P[self.id] = value

    @property
    def descriptor(self) -> np.ndarray:
        """Of the latest observation (follows slow appearance change)."""
        return self.store.D[self.id].copy()

    @descriptor.setter
    def descriptor(self, value) -> None:
        self.store.D[self.id] = value

    @property
    def scale(self) -> float:
        """The creating keypoint's sigma x its depth: the pyramid scale it would have at 1 m, so at depth d it
        is predicted at sigma scale / d (ORB-SLAM2's PredictScale). NaN: a single-scale front end."""
        return float(self.store.S[self.id])


class Map:
    def __init__(self) -> None:
        self._keyframes: dict[int, Keyframe] = {}  # id -> keyframe, in insertion (= id) order
        self.landmarks: dict[int, Landmark] = {}
        self._next_landmark = 0
        self.next_keyframe_id = 0  #: the id the next keyframe gets
        self.n_culled = 0  #: keyframes removed as redundant
        self.version = 0  #: bumped whenever landmark positions or observations change in bulk (BA, culling)
        self._edits = 0  # bumped by every change of an observation: the caches' key
        self._graph: dict[int, dict[int, int]] = {}  # keyframe id -> {covisible keyframe id: shared landmarks}
        self._ranked_cache: dict[int, list[int]] = {}  # keyframe id -> its neighbours, ranked (dropped on change)
        self._store = LandmarkStore()

    def __len__(self) -> int:
        return len(self._keyframes)

    @property
    def edits(self) -> int:
        """A counter that every change of an observation, landmark or keyframe bumps (a cache key)."""
        return self._edits

    @property
    def keyframes(self) -> list[Keyframe]:
        """The map's keyframes, oldest first (a copy: add and remove through the methods)."""
        return list(self._keyframes.values())

    def keyframe(self, kf_id: int) -> Keyframe:
        return self._keyframes[int(kf_id)]

    def __contains__(self, kf_id: int) -> bool:
        return int(kf_id) in self._keyframes

    def add_keyframe(self, kf: Keyframe) -> Keyframe:
        if kf.id < self.next_keyframe_id:
            raise ValueError(f"keyframe id {kf.id} is not new (the next free id is {self.next_keyframe_id})")
        self._keyframes[int(kf.id)] = kf
        self._graph[int(kf.id)] = {}
        self.next_keyframe_id = int(kf.id) + 1
        self._edits += 1
        return kf

    def remove_keyframe(self, kf_id: int) -> Keyframe:
        """Take a keyframe out of the map with its observations (a landmark left unobserved goes too)."""
        kf = self._keyframes[int(kf_id)]
        for kp in kf.observed():
            self.remove_observation(int(kf.landmark_ids[kp]), kf.id)
        del self._keyframes[int(kf_id)]
        del self._graph[int(kf_id)]  # empty now: its observations are gone
        self._ranked_cache.pop(int(kf_id), None)
        self._edits += 1
        self.n_culled += 1
        self.version += 1
        return kf

    def redundant_keyframe(self, kf: Keyframe, max_depth: float, min_observers: int = 3,
                           ratio: float = 0.9) -> bool:
        """ORB-SLAM2's keyframe culling test (``LocalMapping::KeyFrameCulling``): more than ``ratio`` of the
        keyframe's close landmarks (depth in (0, ``max_depth``], ORB-SLAM2's ``ThDepth``) are observed by at
        least ``min_observers`` other keyframes, so the map loses nothing without it. ORB-SLAM2 also asks
        those observers to see the point at the same or a finer pyramid level; a learned front end has no
        pyramid, so every observation counts here."""
        kp = kf.observed()
        kp = kp[(kf.z[kp] > 0) & (kf.z[kp] <= max_depth)]
        if not len(kp):
            return False
        redundant = sum(len(self.landmarks[int(lid)].observations) - 1 >= min_observers
                        for lid in kf.landmark_ids[kp])
        return redundant > ratio * len(kp)

    def move_keyframes(self, poses: dict[int, np.ndarray], skip=frozenset()) -> None:
        """Give keyframes new poses (id -> T_wc) and move each landmark (but those in ``skip``) rigidly with
        its reference keyframe, the lowest-id keyframe observing it now (its creator while that still does):
        ORB-SLAM2 corrects map points with their reference keyframe after a loop, and a keyframe's own depth
        points must follow it after any pose change."""
        motions = {}
        for kid, T in poses.items():
            kf = self._keyframes[int(kid)]
            T = np.asarray(T, dtype=float).copy()
            motions[int(kid)] = T @ np.linalg.inv(kf.T_wc)
            kf.T_wc = T
        for lm in self.landmarks.values():
            if lm.id in skip or not lm.observations:
                continue
            M = motions.get(min(lm.observations))
            if M is not None:
                lm.position = M[:3, :3] @ lm.position + M[:3, 3]

    def add_landmark(self, position: np.ndarray, descriptor: np.ndarray, kf: Keyframe, kp: int,
                     scale: float = float("nan")) -> int:
        lid = self._next_landmark
        self._next_landmark += 1
        self._store.put(lid, position, descriptor, scale)
        self.landmarks[lid] = Landmark(lid, {kf.id: kp}, created_kf=kf.id, store=self._store)
        kf.landmark_ids[kp] = lid
        self._edits += 1
        return lid

    def observe(self, lid: int, kf: Keyframe, kp: int) -> None:
        lm = self.landmarks[lid]
        if kf.id in lm.observations:  # two keypoints matched one landmark: keep the first
            return
        self._connect(kf.id, lm.observations, +1)
        lm.observations[kf.id] = kp
        lm.descriptor = kf.features.descriptors[kp]
        kf.landmark_ids[kp] = lid
        self._edits += 1

    def remove_observation(self, lid: int, kf_id: int) -> None:
        lm = self.landmarks.get(lid)
        if lm is None or kf_id not in lm.observations:
            return
        kp = lm.observations.pop(kf_id)
        self._connect(kf_id, lm.observations, -1)
        self._keyframes[kf_id].landmark_ids[kp] = -1
        self._edits += 1
        if not lm.observations:
            del self.landmarks[lid]

    def remove_landmark(self, lid: int) -> None:
        lm = self.landmarks.pop(lid, None)
        if lm is None:
            return
        self._edits += 1
        self._disconnect_all(lm.observations)
        for kid, kp in lm.observations.items():
            self._keyframes[kid].landmark_ids[kp] = -1

    def merge_landmarks(self, keep: int, drop: int) -> None:
        """Map-point fusion: ``drop``'s observations move to ``keep`` (where its keyframe has none yet)."""
        if keep == drop or keep not in self.landmarks or drop not in self.landmarks:
            return
        lm_drop = self.landmarks.pop(drop)
        self._edits += 1
        self._disconnect_all(lm_drop.observations)
        for kid, kp in lm_drop.observations.items():
            kf = self._keyframes[kid]
            kf.landmark_ids[kp] = -1
            if kid not in self.landmarks[keep].observations:
                self.observe(keep, kf, kp)
        lm = self.landmarks[keep]
        lm.visible += lm_drop.visible
        lm.found += lm_drop.found

    def _connect(self, kf_id: int, observers, delta: int) -> None:
        """``kf_id`` gains (+1) or loses (-1) one shared landmark with each of ``observers`` (not itself)."""
        graph, mine = self._graph, self._graph[kf_id]
        for other in observers:
            if other == kf_id:
                continue
            for a, b, edges in ((kf_id, other, mine), (other, kf_id, graph[other])):
                n = edges.get(b, 0) + delta
                if n:
                    edges[b] = n
                else:
                    del edges[b]
                self._ranked_cache.pop(a, None)

    def _disconnect_all(self, observations: dict[int, int]) -> None:
        """A landmark seen by ``observations`` goes: every pair of its observers shares one landmark fewer."""
        kids = list(observations)
        for i, kid in enumerate(kids):
            self._connect(kid, kids[i + 1:], -1)

    def cull_landmarks(self, newest_kf: int, min_found_ratio: float = 0.25, min_visible: int = 10,
                       min_observations: int = 2, after_keyframes: int = 3) -> int:
        """ORB-SLAM2's map-point culling (``LocalMapping::MapPointCulling``); returns how many landmarks were
        removed. Only recent landmarks, created at most ``after_keyframes`` keyframes before ``newest_kf``, are
        on trial, as in ORB-SLAM2 (its ``mlpRecentAddedMapPoints``): one goes when tracking found it in fewer
        than ``min_found_ratio`` of the (at least ``min_visible``) frames it should have been seen in, or
        when, ``after_keyframes`` keyframes after its creation, fewer than ``min_observations`` keyframes
        observe it (a point no later keyframe re-observed is most likely a mismatch or a depth outlier). A
        landmark that passes is kept for good: trying every landmark at every keyframe, as before, emptied
        the old keyframes (on the fr1_rpy head, keyframe 0 ended with 1 landmark of its 600, and the
        next seven with 3-29 each), leaving nothing to recognise on a revisit and the global BA those
        keyframes' poses nearly unconstrained. The map must not be inside a BA (the worker's problem names
        landmark ids)."""
        bad = [lm.id for lm in self.landmarks.values()
               if newest_kf - lm.created_kf <= after_keyframes
               and ((lm.visible >= min_visible and lm.found < min_found_ratio * lm.visible)
                    or (newest_kf - lm.created_kf >= after_keyframes and len(lm.observations) < min_observations))]
        for lid in bad:
            self.remove_landmark(lid)
        if bad:
            self.version += 1
        return len(bad)

    def covisible(self, kf: Keyframe) -> dict[int, int]:
        """Covisibility weights of ``kf``: keyframe id -> number of landmarks shared with it."""
        # Counter's C loop over the observers (the same keys in the same first-seen order as a Python loop).
        lms = self.landmarks
        counts = Counter(chain.from_iterable(lms[lid].observations for lid in kf.landmark_ids.tolist() if lid >= 0))
        counts.pop(kf.id, None)
        return dict(counts)

    def neighbours(self, kf: Keyframe, min_shared: int = 15, fallback: bool = True) -> dict[int, int]:
        """ORB-SLAM2's covisibility-graph neighbours of ``kf``: the keyframes sharing at least ``min_shared``
        landmarks with it (an edge of its graph, 15), or with ``fallback`` the one sharing most when none
        does (tracking and BA want a neighbour; place recognition wants only true edges)."""
        counts = self.covisible(kf)
        strong = {k: n for k, n in counts.items() if n >= min_shared}
        if strong or not fallback:
            return strong
        best = _ranked(counts)[:1]
        return {k: counts[k] for k in best}

    def local_keyframes(self, ref: Keyframe, n: int) -> list[Keyframe]:
        """``ref`` and the ``n - 1`` keyframes sharing most landmarks with it (its covisibility neighbours)."""
        best = self._ranked_neighbours(ref)[: max(n - 1, 0)]
        return [ref] + [self._keyframes[k] for k in best]

    def tracking_keyframes(self, ref: Keyframe, tracked, max_keyframes: int = 80) -> list[Keyframe]:
        """ORB-SLAM2's local keyframes (``Tracking::UpdateLocalKeyFrames``) around a frame that tracked the
        landmarks ``tracked``: ``ref``, every keyframe observing one of them (those sharing most first), and
        after each of these its best covisible neighbour not yet taken, up to ``max_keyframes`` (ORB-SLAM2:
        80). Not carried over: the spanning tree's child and parent that ORB-SLAM2 also adds."""
        lms = self.landmarks
        counts = Counter(chain.from_iterable(lms[lid].observations for lid in tracked if lid in lms))
        order = [ref.id] + [k for k in _ranked(counts) if k != ref.id]
        order = order[:max_keyframes]
        taken = set(order)
        for kid in list(order):
            if len(order) >= max_keyframes:
                break
            # ORB-SLAM2 looks among the 10 best neighbours and takes the first one not yet in.
            new = next((k for k in self._ranked_neighbours(self._keyframes[kid])[:10] if k not in taken), None)
            if new is not None:
                order.append(new)
                taken.add(new)
        return [self._keyframes[k] for k in order]

    def _ranked_neighbours(self, kf: Keyframe) -> list[int]:
        """Ids of the keyframes sharing landmarks with ``kf``, most shared first (ties: newest first), from the
        covisibility graph; kept until ``kf``'s connections change (tracking asks for the same keyframes'
        neighbours frame after frame)."""
        ranked = self._ranked_cache.get(kf.id)
        if ranked is None:
            ranked = self._ranked_cache[kf.id] = _ranked(self._graph[kf.id])
        return ranked

    def covisibility_graph(self) -> dict[int, dict[int, int]]:
        """The kept covisibility graph, keyframe id -> {neighbour id: shared landmarks} (a copy); equal to
        :meth:`covisible` of every keyframe, which counts it afresh."""
        return {k: dict(v) for k, v in self._graph.items()}

    def local_landmarks(self, kfs: list[Keyframe]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ids, world positions, descriptors and scales of the landmarks the keyframes observe (deduplicated,
        in first-seen order as the keyframes list them)."""
        parts = [kf.landmark_ids[kf.landmark_ids >= 0].astype(np.int64) for kf in kfs]
        all_ids = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        if not len(all_ids):
            return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, kfs[0].features.descriptors.shape[1]),
                                                                    kfs[0].features.descriptors.dtype), np.zeros(0)
        _, first = np.unique(all_ids, return_index=True)
        ids = all_ids[np.sort(first)]
        st = self._store
        return ids, st.P[ids], st.D[ids], st.S[ids]


def _ranked(counts: dict[int, int]) -> list[int]:
    """Keyframe ids by shared-landmark count, most first, ties newest first: the one order every covisibility
    ranking of the map uses."""
    return sorted(counts, key=lambda k: (-counts[k], -k))
