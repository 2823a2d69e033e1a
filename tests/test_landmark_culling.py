"""Landmark culling (ORB-SLAM2's ``LocalMapping::MapPointCulling``): only recent landmarks are on trial; one
that passed its trial stays however rarely later frames find it (a revisit, a loop and the global BA need
the old keyframes' points)."""

from __future__ import annotations

import numpy as np

from advslam.slam.features import Features
from advslam.slam.map import Keyframe, Map


def _map(n_keyframes: int = 7, n: int = 8) -> tuple[Map, list[Keyframe]]:
    smap = Map()
    kfs = []
    for k in range(n_keyframes):
        feats = Features(np.zeros((n, 2), np.float32), np.ones(n, np.float32), np.zeros((n, 32), np.uint8))
        kfs.append(smap.add_keyframe(Keyframe(k, k, float(k), np.eye(4), feats, np.zeros((n, 2)), np.ones(n),
                                              np.full(n, -1, np.int64))))
    return smap, kfs


def _landmark(smap: Map, kfs: list[Keyframe], created: int, observers: int, visible: int, found: int,
              kp: int) -> int:
    lid = smap.add_landmark(np.array([0.0, 0.0, 1.0]), np.zeros(32, np.uint8), kfs[created], kp)
    for k in range(created + 1, created + observers):
        smap.observe(lid, kfs[k], kp)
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
