"""Map-point fusion into the covisible keyframes (ORB-SLAM2's ``SearchInNeighbors``, forward half): what a new
keyframe's landmarks may become in the older keyframes, on real frames."""

from __future__ import annotations

import numpy as np
import pytest

from advslam.errors import SlamError
from advslam.slam.geometry import project
from advslam.slam.config import SlamConfig
from advslam.slam.local_mapping import LocalMapping
from advslam.slam.system import Slam
from advslam.slam.pose_optimization import CHI2_STEREO
from advslam.slam.search import descriptor_distance


def _run(xyz_head, monkeypatch, **overrides):
    """orb/orbslam2 over 60 frames of the fr1_xyz head; every fusion's new observations, checked in place."""
    from advslam.data.tum import TumSequence

    seq = TumSequence(xyz_head, max_frames=60)
    slam = Slam(seq.camera, SlamConfig(features="orb", profile="orbslam2", **overrides))
    fusions = []
    fuse_into, fuse_neighbours = LocalMapping.fuse_into, LocalMapping.fuse_neighbours
    inside = []  # set while a keyframe's landmarks go to its neighbours

    def checked_fuse_into(self, target, ids, P, D, S, max_distance):
        if inside:  # ORB-SLAM2's stricter fusion distance for binary descriptors
            assert max_distance <= self.config.fuse_max_hamming
        # the rows given are the landmarks' current descriptors (a fusion changes those it fuses)
        assert all((D[k] == self.map.landmarks[int(lid)].descriptor).all() for k, lid in enumerate(ids.tolist())
                   if lid in self.map.landmarks)
        before = target.landmark_ids.copy()
        n = fuse_into(self, target, ids, P, D, S, max_distance)
        changed = np.flatnonzero(target.landmark_ids != before)
        assert (before[changed] == -1).all(), "fusion only fills free keypoints"
        assert len(changed) == n
        for kp in changed.tolist():
            lid = int(target.landmark_ids[kp])
            assert lid in ids.tolist(), "only the landmarks given are fused"
            lm = self.map.landmarks[lid]
            assert lm.observations[target.id] == kp and target.z[kp] > 0
            uv, _ = project(self.camera, target.T_wc, lm.position[None])
            sigma = float(np.asarray(target.features.sigmas(np.array([kp])))[0])
            assert ((uv[0] - target.uv[kp]) ** 2).sum() < CHI2_STEREO * sigma ** 2
            d = descriptor_distance(D[ids == lid], target.features.descriptors[kp][None])[0]
            assert d <= max_distance
        return n

    def spy(self, kf):
        before = {k.id: k.landmark_ids.copy() for k in self.map.keyframes}
        own = set(kf.landmark_ids[kf.landmark_ids >= 0].tolist())
        inside.append(kf.id)
        n = fuse_neighbours(self, kf)
        inside.pop()
        added = 0
        for other in self.map.keyframes:
            new = other.landmark_ids[other.landmark_ids != before[other.id]]
            assert other.id != kf.id or not len(new), "the new keyframe itself gains nothing"
            assert set(new.tolist()) <= own, "only the new keyframe's landmarks are fused"
            added += len(new)
        assert n == added
        fusions.append(n)
        return n

    monkeypatch.setattr(LocalMapping, "fuse_into", checked_fuse_into)
    monkeypatch.setattr(LocalMapping, "fuse_neighbours", spy)
    for f in seq:
        slam.process(f)
    return slam, slam.result(), fusions


def test_new_landmarks_are_fused_into_older_keyframes_within_the_gates(xyz_head, monkeypatch):
    slam, res, fusions = _run(xyz_head, monkeypatch)
    assert len(fusions) == sum(r.keyframe for r in res.records) - 1  # every keyframe after the first
    assert sum(fusions) > 0
    assert res.tracked.all()
    assert slam.map.covisibility_graph() == {kf.id: slam.map.covisible(kf) for kf in slam.map.keyframes}


def test_fusion_off_fuses_nothing(xyz_head, monkeypatch):
    _, res, fusions = _run(xyz_head, monkeypatch, fuse_neighbours=0)
    assert fusions == [] and res.n_keyframes >= 2


@pytest.mark.parametrize("name", ["fuse_neighbours", "fuse_max_hamming"])
def test_a_negative_fusion_setting_is_refused(name):
    with pytest.raises(SlamError, match=f"{name} must be >= 0 \\(got -1\\)"):
        SlamConfig(**{name: -1})
