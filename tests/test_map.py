"""The map's own rules: landmark culling (ORB-SLAM2's ``LocalMapping::MapPointCulling``: only recent landmarks
are on trial, and one that passed stays however rarely later frames find it: a revisit, a loop and the global
BA need the old keyframes' points), and the local map tracking searches (``Tracking::UpdateLocalKeyFrames``:
the keyframes that observe what the last frame tracked, each followed by its best covisible neighbour), with
a cache that follows every edit of the map."""

from __future__ import annotations

from collections import Counter

import numpy as np

from advslam.slam.features import Features
from advslam.slam.map import Keyframe, Map


def _map(n_keyframes: int = 7, n: int = 10) -> tuple[Map, list[Keyframe]]:
    smap = Map()
    kfs = []
    for k in range(n_keyframes):
        feats = Features(np.zeros((n, 2), np.float32), np.ones(n, np.float32), np.zeros((n, 32), np.uint8))
        kfs.append(smap.add_keyframe(Keyframe(k, k, float(k), np.eye(4), feats, np.zeros((n, 2)), np.ones(n),
                                              np.full(n, -1, np.int64))))
    return smap, kfs


def _seen_by(smap: Map, kfs: list[Keyframe], observers: list[int], kp: int) -> int:
    """A landmark at keypoint ``kp``, created by the first of ``observers`` and observed by the others."""
    lid = smap.add_landmark(np.zeros(3), np.zeros(32, np.uint8), kfs[observers[0]], kp)
    for k in observers[1:]:
        smap.observe(lid, kfs[k], kp)
    return lid


def _landmark(smap: Map, kfs: list[Keyframe], created: int, observers: int, visible: int, found: int,
              kp: int) -> int:
    lid = _seen_by(smap, kfs, list(range(created, created + observers)), kp)
    smap.landmarks[lid].visible, smap.landmarks[lid].found = visible, found
    return lid


def test_only_recent_landmarks_are_culled():
    smap, kfs = _map()
    old_rare = _landmark(smap, kfs, created=0, observers=2, visible=40, found=2, kp=0)  # found 5 %, but old
    old_single = _landmark(smap, kfs, created=1, observers=1, visible=0, found=0, kp=1)  # past its trial
    new_rare = _landmark(smap, kfs, created=5, observers=2, visible=12, found=2, kp=2)  # found 17 %, recent
    new_good = _landmark(smap, kfs, created=5, observers=2, visible=12, found=6, kp=3)
    judged_single = _landmark(smap, kfs, created=3, observers=1, visible=0, found=0, kp=4)  # 3 keyframes on
    young_single = _landmark(smap, kfs, created=4, observers=1, visible=0, found=0, kp=5)  # 2: not yet
    few_visible = _landmark(smap, kfs, created=6, observers=1, visible=9, found=0, kp=6)  # too few to judge
    version = smap.version
    assert smap.cull_landmarks(newest_kf=6) == 2
    assert set(smap.landmarks) == {old_rare, old_single, new_good, young_single, few_visible}
    assert new_rare not in smap.landmarks and judged_single not in smap.landmarks
    assert kfs[5].landmark_ids[2] == -1 and kfs[6].landmark_ids[2] == -1  # its observations went with it
    assert smap.version > version
    assert smap.cull_landmarks(newest_kf=6) == 0 and smap.version == version + 1


def test_tracking_keyframes_are_the_observers_of_the_tracked_points_and_their_best_neighbours():
    smap, kfs = _map()
    tracked = {_seen_by(smap, kfs, [1, 2], 0), _seen_by(smap, kfs, [2, 3], 1)}
    _seen_by(smap, kfs, [3, 4], 2)  # keyframe 4 is covisible with 3 only
    _seen_by(smap, kfs, [1, 5], 3)  # keyframe 5 with 1 only
    shared = [_seen_by(smap, kfs, [2, 6], 4 + i) for i in range(2)]  # keyframe 6: 2's best neighbour

    def ids(**kw):
        return [kf.id for kf in smap.tracking_keyframes(kfs[0], tracked, **kw)]

    # The reference first; then the observers, most tracked points first (ties: newest first); then, after
    # each in that order, its best neighbour not yet taken.
    assert ids() == [0, 2, 3, 1, 6, 4, 5]
    assert ids(max_keyframes=5) == [0, 2, 3, 1, 6]
    assert ids(max_keyframes=2) == [0, 2]
    assert [kf.id for kf in smap.tracking_keyframes(kfs[0], set())] == [0]  # nothing tracked: the reference
    # The neighbour ranking is cached, and every edit of the map refreshes it: without the two landmarks it
    # shares with 6, keyframe 2 has no neighbour left to add (3 and 1 are in already).
    for lid in shared:
        smap.remove_landmark(lid)
    assert ids() == [0, 2, 3, 1, 4, 5]
    smap.observe(_seen_by(smap, kfs, [3], 6), kfs[6], 6)  # 3 and 6 now share one: 6 ranks above 4 (newer)
    assert ids() == [0, 2, 3, 1, 6, 5]


def test_without_a_tracked_frame_the_local_map_is_the_reference_and_its_covisible_keyframes():
    smap, kfs = _map()
    _seen_by(smap, kfs, [0, 1], 0)
    _seen_by(smap, kfs, [0, 2], 1)
    _seen_by(smap, kfs, [0, 2], 2)
    assert [kf.id for kf in smap.local_keyframes(kfs[0], 10)] == [0, 2, 1]
    assert [kf.id for kf in smap.local_keyframes(kfs[0], 2)] == [0, 2]


def _graph_as_counted(smap: Map) -> dict[int, dict[int, int]]:
    return {kf.id: smap.covisible(kf) for kf in smap.keyframes}


def test_the_kept_covisibility_graph_follows_every_edit():
    """The graph kept edit by edit equals the one counted afresh from the observations after each of a random
    run of observations, removals, landmark deletions, fusions and keyframe removals."""
    rng = np.random.default_rng(0)
    smap, kfs = _map(n_keyframes=8, n=40)
    done, edges = Counter(), []
    for step in range(400):
        live = [kf for kf in kfs if kf.id in smap]
        op = int(rng.choice(6, p=[0.3, 0.25, 0.15, 0.1, 0.15, 0.05]))
        kf = live[rng.integers(len(live))]
        free = np.flatnonzero(kf.landmark_ids < 0)
        if op <= 1 and len(free):  # a new landmark, seen by a few more keyframes
            others = [k.id for k in live if k.id != kf.id]
            observers = [kf.id, *rng.choice(others, size=min(len(others), int(rng.integers(0, 4))), replace=False)]
            kp = int(free[0])
            lid = smap.add_landmark(np.zeros(3), np.zeros(32, np.uint8), kf, kp)
            for k in observers[1:]:
                other = smap.keyframe(k)
                if other.landmark_ids[kp] < 0:
                    smap.observe(lid, other, kp)
        elif smap.landmarks:
            lid = list(smap.landmarks)[rng.integers(len(smap.landmarks))]
            if op == 2:
                smap.remove_observation(lid, next(iter(smap.landmarks[lid].observations)))
            elif op == 3:
                smap.remove_landmark(lid)
            elif op == 4:
                smap.merge_landmarks(list(smap.landmarks)[rng.integers(len(smap.landmarks))], lid)
            elif len(live) > 4 and kf.id != 0:
                smap.remove_keyframe(kf.id)
            else:
                continue
        else:
            continue
        done[op] += 1
        graph = smap.covisibility_graph()
        assert graph == _graph_as_counted(smap), f"step {step}, op {op}"
        edges.append(sum(map(len, graph.values())))
    # Every kind of edit happened, on a graph with edges most of the time.
    assert all(done[op] for op in range(6)) and np.median(edges) > 10, (done, np.median(edges))


def test_local_landmarks_rows_follow_every_landmark_edit():
    """The local map's rows are gathered from the map's landmark store: they equal each landmark's position,
    descriptor and scale after it is created, moved (BA, a loop), re-described (an observation) or removed,
    past the store's first growth too; and a landmark's attributes are copies, not views into the store."""
    n = 1500  # past the store's first capacity (1024)
    smap, kfs = _map(n_keyframes=2, n=n)
    rng = np.random.default_rng(0)
    for kp in range(n):
        smap.add_landmark(rng.normal(size=3), rng.integers(0, 256, 32).astype(np.uint8), kfs[0], kp,
                          scale=float(kp))
    smap.landmarks[7].position = np.array([1.0, 2.0, 3.0])
    smap.move_keyframes({0: np.diag([1.0, 1.0, 1.0, 1.0]) + np.eye(4, k=3) * 0.5})  # a motion of the creator
    kfs[1].features.descriptors[5] = 9
    smap.observe(5, kfs[1], 5)
    smap.remove_observation(3, 0)
    held = smap.landmarks[9].position
    held += 100.0
    ids, P, D, S = smap.local_landmarks([kfs[1], kfs[0]])
    assert ids[0] == 5 and set(ids.tolist()) == set(range(n)) - {3} and len(ids) == n - 1
    for k, lid in enumerate(ids.tolist()):
        lm = smap.landmarks[lid]
        np.testing.assert_array_equal(P[k], lm.position)
        np.testing.assert_array_equal(D[k], lm.descriptor)
        assert S[k] == lm.scale == float(lid)
    np.testing.assert_array_equal(P[ids == 7][0], [1.5, 2.0, 3.0])
    assert (D[ids == 5] == 9).all() and P.dtype == np.float64 and D.dtype == np.uint8
    assert 3 not in smap.landmarks and abs(smap.landmarks[9].position).max() < 50
