"""Keyframe culling (ORB-SLAM2's ``KeyFrameCulling``): which keyframes count as redundant, what removing one
does to the map, and that a run that culls keeps every frame's pose, keyframe 0 and the loop closer's
database consistent."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from advslam.slam.features import Features
from advslam.slam.map import Keyframe, Map
from advslam.slam.config import SlamConfig
from advslam.slam.local_mapping import LocalMapping
from advslam.slam.system import Slam


def _keyframe(kid: int, n: int, z: float = 1.0) -> Keyframe:
    feats = Features(np.zeros((n, 2), np.float32), np.ones(n, np.float32), np.zeros((n, 32), np.uint8))
    return Keyframe(kid, kid, float(kid), np.eye(4), feats, np.zeros((n, 2)), np.full(n, z),
                    np.full(n, -1, np.int64))


def _map_with_observers(observers: list[int], n_points: int = 10) -> tuple[Map, list[Keyframe]]:
    """Keyframe 0 sees ``n_points`` landmarks; landmark i is also seen by ``observers[i]`` other keyframes."""
    smap = Map()
    kfs = [smap.add_keyframe(_keyframe(k, n_points)) for k in range(1 + max(observers))]
    for i, extra in enumerate(observers):
        lid = smap.add_landmark(np.array([0.0, 0.0, 1.0]), np.zeros(32, np.uint8), kfs[0], i)
        for k in range(1, 1 + extra):
            smap.observe(lid, kfs[k], i)
    return smap, kfs


def test_a_keyframe_whose_points_three_others_see_is_redundant():
    smap, kfs = _map_with_observers([3] * 10)
    assert smap.redundant_keyframe(kfs[0], max_depth=3.1)
    # 9 of 10 is not "more than 90 %"; two observers is not enough
    smap, kfs = _map_with_observers([3] * 9 + [2])
    assert not smap.redundant_keyframe(kfs[0], max_depth=3.1)
    smap, kfs = _map_with_observers([2] * 10)
    assert not smap.redundant_keyframe(kfs[0], max_depth=3.1)


def test_only_close_points_count_and_a_keyframe_without_any_is_kept():
    smap, kfs = _map_with_observers([3] * 9 + [0])
    kfs[0].z[9] = 5.0  # the one point nobody else sees is far: ORB-SLAM2 ignores it
    assert smap.redundant_keyframe(kfs[0], max_depth=3.1)
    assert not smap.redundant_keyframe(kfs[0], max_depth=6.0)
    kfs[0].z[:] = 0.0  # no depth at all: nothing says it is redundant
    assert not smap.redundant_keyframe(kfs[0], max_depth=3.1)


def test_removing_a_keyframe_keeps_the_other_ids_and_drops_its_observations():
    smap, kfs = _map_with_observers([3, 3, 0])
    only_k0 = int(kfs[0].landmark_ids[2])
    version = smap.version
    smap.remove_keyframe(0)
    assert 0 not in smap and len(smap) == 3 and smap.n_culled == 1 and smap.version > version
    assert [k.id for k in smap.keyframes] == [1, 2, 3]
    assert smap.keyframe(3) is kfs[3]  # ids are keys, not positions
    assert only_k0 not in smap.landmarks  # seen by the culled keyframe alone
    assert all(0 not in lm.observations for lm in smap.landmarks.values())
    assert smap.covisible(kfs[1]) == {2: 2, 3: 2}
    with pytest.raises(ValueError, match="not new"):
        smap.add_keyframe(_keyframe(2, 1))  # an id is never reused
    smap.add_keyframe(_keyframe(4, 1))
    assert smap.next_keyframe_id == 5


class _SpyCloser:
    """A loop closer that closes nothing and records what culling asks of it."""

    def __init__(self, protect: set[int]):
        self.protect, self.removed = protect, []

    def on_keyframe(self, smap, kf):
        return None

    def finish(self, smap):
        return None

    def protected(self):
        return self.protect

    def remove(self, kf_id):
        self.removed.append(kf_id)


def test_a_run_that_culls_keeps_every_frame_pose_and_the_protected_keyframes(xyz_head, monkeypatch):
    from advslam.data.tum import TumSequence

    seq = TumSequence(xyz_head)
    spy = _SpyCloser(protect={2})
    config = SlamConfig(features="orb", profile="orbslam2", use_loop_closure=True, cull_keyframes=True)
    slam = Slam(seq.camera, config, loop=spy)
    moved = []
    cull = LocalMapping.cull_keyframes

    def checked(self, kf):
        before = [self.tracking.world_pose(r) for r in self.system.records]
        n = cull(self, kf)
        after = [self.tracking.world_pose(r) for r in self.system.records]
        moved.append(max((np.abs(a - b).max() for a, b in zip(before, after)), default=0.0))
        return n

    monkeypatch.setattr(LocalMapping, "cull_keyframes", checked)
    for f in seq:
        slam.process(f)
    res = slam.result()
    assert res.n_culled_keyframes >= 1 and res.n_culled_keyframes == len(spy.removed)
    assert res.n_keyframes == len(slam.map) == sum(r.keyframe for r in res.records) - res.n_culled_keyframes
    assert max(moved) < 1e-9  # re-parenting re-expresses a frame's pose, it does not move it
    assert 0 in slam.map and 2 in slam.map and not {0, 2} & set(spy.removed)
    live = {kf.id for kf in slam.map.keyframes}
    assert all(r.ref_keyframe in live for r in res.records if r.tracked)
    assert np.isfinite(res.poses).all() and res.tracked.all()
    # The covisibility graph kept through the cullings is the one the observations give.
    assert slam.map.covisibility_graph() == {kf.id: slam.map.covisible(kf) for kf in slam.map.keyframes}


def test_culling_off_culls_nothing(xyz_head):
    from advslam.data.tum import TumSequence

    seq = TumSequence(xyz_head, max_frames=40)
    slam = Slam(seq.camera, SlamConfig(features="orb", profile="orbslam2", cull_keyframes=False))
    for f in seq:
        slam.process(f)
    res = slam.result()
    assert res.n_culled_keyframes == 0 and res.n_keyframes == sum(r.keyframe for r in res.records)


def test_the_ba_window_takes_only_keyframes_that_share_enough_points():
    """With ORB-SLAM2's covisibility edge (15 shared landmarks), only neighbours are optimised beside the
    newest keyframe: a keyframe sharing a handful of points would rest its free pose on them."""
    from advslam.slam.ba import build_problem

    smap = Map()
    kfs = [smap.add_keyframe(_keyframe(k, 40, z=2.0)) for k in range(4)]
    rng = np.random.default_rng(0)
    for i in range(40):  # keyframe 3 (the newest) sees all 40 points, 1 and 2 see 30, 0 sees 4 of them
        lid = smap.add_landmark(rng.normal(size=3) + [0, 0, 3], np.zeros(32, np.uint8), kfs[3], i)
        for k, n in ((1, 30), (2, 30), (0, 4)):
            if i < n:
                smap.observe(lid, kfs[k], i)
    for kf in kfs:
        kf.uv[:] = rng.uniform(0, 400, size=kf.uv.shape)
    camera = SimpleNamespace(fx=500.0, fy=500.0, cx=320.0, cy=240.0)
    p = build_problem(smap, camera, window=10, min_covisible=15)
    free = set(p.kf_ids[p.n_fixed:].tolist())
    assert free == {1, 2, 3} and 0 in p.kf_ids[:p.n_fixed]  # keyframe 0 takes part, held
    p = build_problem(smap, camera, window=10, min_covisible=31)  # nobody qualifies: the best one joins
    assert set(p.kf_ids[p.n_fixed:].tolist()) == {2, 3}  # (of two equal, the newer)
