"""Local-map tracking (guided search, robust pose optimisation), honest loss, profiles and the loop-closure
hook. The end-to-end cases run ORB on short synthetic sequences, where the front end does not matter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from advslam.data.synth import SYNTH_CAMERA as CAM
from advslam.errors import SlamError
from advslam.slam.geometry import pose_delta, project
from advslam.slam.config import SlamConfig
from advslam.slam.system import Slam
from advslam.slam.profiles import ABLATION, PROFILES, SWITCHES
from advslam.slam.run import run_slam
from advslam.slam.pose_optimization import optimize_pose
from advslam.slam.search import KeypointIndex, search_by_projection


def _scene(n=400, seed=0):
    rng = np.random.default_rng(seed)
    P = rng.uniform([-1.5, -1.0, 1.0], [1.5, 1.0, 3.5], size=(n, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    T[:3, 3] = [0.1, -0.05, 0.2]
    uv, z = project(CAM, T, P)
    return rng, P, T, uv, z


def test_pose_optimisation_recovers_the_pose_and_rejects_outliers():
    rng, P, T, uv, z = _scene()
    uv = uv + rng.normal(0, 0.5, uv.shape)
    bad = rng.choice(len(P), 60, replace=False)
    uv[bad] += rng.uniform(20, 60, (60, 2)) * rng.choice([-1, 1], (60, 2))
    z = z.copy()
    z[:50] = 0.0  # keypoints without depth: the monocular residual only
    T0 = T.copy()
    T0[:3, :3] = Rotation.from_rotvec([0.03, 0.02, -0.02]).as_matrix() @ T[:3, :3]
    T0[:3, 3] += [0.03, -0.02, 0.04]
    fit = optimize_pose(CAM, T0, P, uv, z)
    dt, dr = pose_delta(fit.T_wc, T)
    assert dt < 0.005 and dr < 0.2, (dt, dr)
    assert not np.isin(bad, fit.inliers).any()
    assert len(fit.inliers) >= 0.95 * (len(P) - len(bad))
    assert 0.2 < fit.rmse_px < 1.0


def test_pose_optimisation_weighs_each_keypoint_by_its_pyramid_sigma():
    """ORB-SLAM2's invSigma2: a keypoint of a coarse pyramid level (sigma s px) has its residuals in units of
    s and a gate of chi2 * s^2, so its larger pixel noise is neither an outlier nor a pull on the pose; one
    sigma of 1 for all is the same bits as the scalar default."""
    rng, P, T, uv, z = _scene()
    sigma = 1.2 ** rng.integers(0, 8, len(P)).astype(float)
    noisy = uv + rng.normal(0, 1.0, uv.shape) * sigma[:, None]
    weighted = optimize_pose(CAM, T, P, noisy, z, sigma_px=sigma)
    flat = optimize_pose(CAM, T, P, noisy, z)
    coarse = sigma > 2.5
    assert np.isin(np.flatnonzero(coarse), weighted.inliers).mean() > 0.8  # kept at their own gate
    assert np.isin(np.flatnonzero(coarse), flat.inliers).mean() < 0.5  # at 1 px they fall outside it
    assert pose_delta(weighted.T_wc, T)[0] < 0.004
    assert 0.5 < weighted.rmse_px < 1.2  # in sigmas: about 1 for a true pose
    ones = optimize_pose(CAM, T, P, noisy, z, sigma_px=np.ones(len(P)))
    np.testing.assert_array_equal(ones.T_wc, flat.T_wc)
    np.testing.assert_array_equal(ones.inliers, flat.inliers)
    assert ones.rmse_px == flat.rmse_px


def test_guided_search_matches_near_the_projection_only():
    rng, P, T, uv, z = _scene(n=300, seed=1)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < CAM.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CAM.height)
    D = rng.integers(0, 256, (len(P), 32), dtype=np.uint8)
    order = rng.permutation(len(P))  # keypoints in another order, 1 px off their map point
    kp_uv, kp_d = uv[order] + 1.0, D[order]
    index = KeypointIndex(kp_uv)
    i_kp, i_lm, visible = search_by_projection(CAM, T, P, D, index, kp_d, radius=5.0, ratio=0.9, max_distance=64)
    assert (visible == inside).all() and inside.sum() > len(P) / 2
    assert len(i_kp) >= 0.95 * visible.sum() and (order[i_kp] == i_lm).all()
    # A prediction 40 px off (well beyond the radius) finds nothing, even with the right descriptors.
    T_off = T.copy()
    T_off[:3, :3] = Rotation.from_rotvec([0, 40 / CAM.fx, 0]).as_matrix() @ T[:3, :3]
    assert len(search_by_projection(CAM, T_off, P, D, index, kp_d, 5.0, 0.9, 64)[0]) < 10


def test_guided_search_predicts_each_map_points_pyramid_level():
    """ORB-SLAM2's SearchByProjection for a multi-scale front end: a map point of sigma s at 1 m is predicted
    at level ceil(log_1.2(s / z)) from depth z, searched in the radius times that level's scale, and matched
    only to keypoints of that level or the one below; NaN scales search as a single-scale front end."""
    rng, P, T, uv, z = _scene(n=300, seed=2)
    keep = (z > 0) & (uv[:, 0] >= 30) & (uv[:, 0] < CAM.width - 30) & (uv[:, 1] >= 30) & (uv[:, 1] < CAM.height - 30)
    P, uv, z = P[keep], uv[keep], z[keep]
    D = rng.integers(0, 256, (len(P), 32), dtype=np.uint8)
    pyramid = (1.2, 8)
    scales = 1.2 ** 4 * z  # every map point predicted at level 4 (scale 2.07) from where it is seen
    offset = np.array([20.0, 0.0])  # beyond a 10 px radius, inside 10 x 2.07

    def search(level, sc=scales, pyr=pyramid):
        index = KeypointIndex(uv + offset, np.full(len(P), 1.2 ** level), pyr)
        return search_by_projection(CAM, T, P, D, index, D, 10.0, 0.9, 64, sc)

    same = search(4)
    assert len(same[0]) >= 0.95 * len(P) and (same[0] == same[1]).all()  # found at 20 px: the scaled radius
    assert len(search(3)[0]) == len(same[0])  # the level below: still a candidate
    assert len(search(5)[0]) == len(search(2)[0]) == 0  # above, or two below: not
    assert len(search(6, sc=np.full(len(P), np.nan))[0]) == 0  # unknown scale: the plain 10 px
    assert len(search(4, pyr=None)[0]) == 0  # single-scale: 10 px, every level
    # Ten nearer keypoints of level 0 around each projection do not crowd out the level-4 one.
    decoys = np.repeat(uv, 10, axis=0) + rng.uniform(-3, 3, (10 * len(P), 2))
    kp_uv = np.vstack([uv + offset, decoys])
    kp_sigma = np.r_[np.full(len(P), 1.2 ** 4), np.ones(len(decoys))]
    kp_d = np.vstack([D, rng.integers(0, 256, (len(decoys), 32), dtype=np.uint8)])
    index = KeypointIndex(kp_uv, kp_sigma, pyramid)
    i_kp, i_lm, _ = search_by_projection(CAM, T, P, D, index, kp_d, 10.0, 0.9, 64, scales)
    assert len(i_kp) >= 0.95 * len(P) and (i_kp == i_lm).all()
    # The index serves every search of its frame: a second search (another pose, as the motion model's
    # wider radius or the local map's) gives the same answer as a fresh index, from the per-level trees
    # built by the first.
    assert set(index._levels) == {3, 4}  # only the two levels searched were indexed
    again = search_by_projection(CAM, T, P, D, index, kp_d, 10.0, 0.9, 64, scales)
    fresh = search_by_projection(CAM, T, P, D, KeypointIndex(kp_uv, kp_sigma, pyramid), kp_d, 10.0, 0.9, 64, scales)
    for a, b, c in zip(again, fresh, (i_kp, i_lm, _)):
        np.testing.assert_array_equal(a, b), np.testing.assert_array_equal(a, c)
    with pytest.raises(SlamError, match="sigma"):
        KeypointIndex(kp_uv, None, pyramid)


def test_profiles_set_defaults_and_switches_override():
    assert set(PROFILES) == {"full", "orbslam2", "vo"}
    for name, switches in PROFILES.items():
        cfg = SlamConfig(features="orb", profile=name)
        assert {k: getattr(cfg, k) for k in SWITCHES} == switches
    assert SlamConfig(features="orb", profile="orbslam2", use_odometry=True).use_odometry is True
    assert SlamConfig(features="orb", profile="full", use_ba=False).use_ba is False
    with pytest.raises(SlamError, match="unknown SLAM profile 'gcnslam'"):
        SlamConfig(profile="gcnslam")


def test_the_ablation_ladder_adds_parts_one_step_at_a_time_up_to_full():
    steps = list(ABLATION.values())
    assert list(ABLATION)[:2] == ["odometry", "pnp"] and not steps[0]["use_pnp"] and not steps[1]["use_odometry"]
    for before, after in zip(steps[1:], steps[2:]):  # past PnP only, every step turns parts on, none off
        added = {k for k in after if after[k] != before[k]}
        assert added and all(after[k] for k in added), (before, after)
    assert steps[-1] == {"use_pnp": True, **PROFILES["full"]}
    for switches in steps:  # each step is a config the pipeline accepts, with exactly the step's switches
        cfg = SlamConfig(features="orb", **switches)
        assert {k: getattr(cfg, k) for k in switches} == switches


@pytest.fixture(scope="module")
def kidnapped(tmp_path_factory):
    """A synthetic sequence with 15 frames of another scene (another seed) spliced into its middle."""
    from advslam.data.synth import ensure_synthetic
    from advslam.data.tum import TumSequence

    root = tmp_path_factory.mktemp("synth")
    base = TumSequence(ensure_synthetic(frames=50, seed=0, root=root))
    other = TumSequence(ensure_synthetic(frames=15, seed=1, root=root))
    frames = list(base)
    spliced = list(range(18, 33))
    for k, i in enumerate(spliced):
        frames[i] = frames[i].replace(rgb=other[k].rgb, depth=other[k].depth)
    return base, frames, spliced


def _gt_in_first_frame(seq, result):
    from evo.core import sync

    from advslam.eval.metrics import read_tum

    gt = read_tum(seq.groundtruth_path)
    i_e, i_g = sync.matching_time_indices(result.timestamps, gt.timestamps, 0.01)
    G = dict(zip(i_e, i_g))
    W = np.linalg.inv(gt.poses_se3[G[0]])
    return {i: W @ gt.poses_se3[G[i]] for i in G}


@pytest.mark.parametrize("profile", ["full", "orbslam2"])
def test_kidnap_is_lost_then_relocalises_to_the_right_pose(kidnapped, profile):
    base, frames, spliced = kidnapped
    res = run_slam(frames, base.camera, SlamConfig(features="orb", profile=profile),
                   gt_path=base.groundtruth_path, progress=False)
    lost = ~res.tracked
    assert lost[spliced].mean() >= 0.8
    assert res.tracked[: spliced[0]].all()
    after = list(range(spliced[-1] + 1, len(frames)))
    back = next(i for i in after if res.tracked[i])
    assert res.records[back].relocalized and back <= after[0] + 3
    gt = _gt_in_first_frame(base, res)
    for i in range(back, len(frames)):
        assert res.tracked[i], f"frame {i} lost after relocalising"
        assert np.linalg.norm(res.poses[i][:3, 3] - gt[i][:3, 3]) < 0.05, i
    assert res.metrics["false_tracked_pct"] <= 1.0


def test_vo_never_relocalises_but_resumes_against_its_keyframe(kidnapped):
    base, frames, spliced = kidnapped
    res = run_slam(frames, base.camera, SlamConfig(features="orb", profile="vo"), gt_path=base.groundtruth_path,
                   progress=False)
    assert not any(r.relocalized for r in res.records)
    assert res.metrics["n_relocalizations"] == 0 and res.metrics["profile"] == "vo"
    assert (~res.tracked[spliced]).mean() >= 0.8
    assert res.metrics["false_tracked_pct"] <= 1.0


class _RecordingLoop:
    """A stand-in loop closer: records its calls and "corrects" the second keyframe by 1 cm at its insertion."""

    def __init__(self):
        self.keyframes, self.finished, self.moved = [], 0, None

    def on_keyframe(self, smap, kf):
        from advslam.slam.loophook import LoopCorrection

        self.keyframes.append(kf.id)
        if kf.id == 1:
            T = smap.keyframe(1).T_wc.copy()
            T[0, 3] += 0.01
            self.moved = T
            return LoopCorrection({1: T}, reason="test")
        return None

    def finish(self, smap):
        self.finished += 1
        return None


def test_loop_hook_is_called_per_keyframe_and_its_correction_applied(kidnapped):
    base, frames, _ = kidnapped
    loop = _RecordingLoop()
    # no culling: the closer asks for keyframe 1, and a closer without protected() cannot keep it
    slam = Slam(base.camera, SlamConfig(features="orb", use_ba=False, cull_keyframes=False), loop=loop)
    for f in frames[:15]:
        slam.process(f)
    res = slam.result()
    slam.result()  # finish() runs the closer's finish once
    assert loop.keyframes == list(range(res.n_keyframes)) and loop.finished == 1  # the first keyframe too
    assert res.n_loop_corrections == 1
    np.testing.assert_array_equal(slam.map.keyframe(1).T_wc, loop.moved)
    # A profile without loop closure never calls it.
    quiet = _RecordingLoop()
    vo = Slam(base.camera, SlamConfig(features="orb", profile="vo"), loop=quiet)
    for f in frames[:8]:
        vo.process(f)
    vo.result()
    assert quiet.keyframes == [] and quiet.finished == 0


def test_frames_without_depth_mid_sequence_track_by_features_or_are_lost(kidnapped):
    base, frames, _ = kidnapped
    frames = list(frames[:18])
    holes = range(8, 12)
    for i in holes:
        frames[i] = frames[i].replace(depth=np.zeros_like(frames[i].depth))
    res = run_slam(frames, base.camera, SlamConfig(features="orb", profile="orbslam2"), progress=False)
    gt = _gt_in_first_frame(base, res)
    for i in range(len(frames)):
        if res.tracked[i]:  # a tracked frame has the right pose; none became a keyframe without depth
            assert np.linalg.norm(res.poses[i][:3, 3] - gt[i][:3, 3]) < 0.05, i
    assert not any(res.records[i].keyframe for i in holes)
    assert res.tracked[12:].all()


def test_a_sequence_that_never_initialises_is_all_lost_with_a_clear_error(kidnapped):
    from advslam.errors import EvalError

    base, frames, _ = kidnapped
    dark = [f.replace(rgb=np.zeros_like(f.rgb)) for f in frames[:4]]
    res = run_slam(dark, base.camera, SlamConfig(features="orb"), progress=False)  # no groundtruth: no evaluation
    assert not res.tracked.any() and all(r.pose is None for r in res.records)
    with pytest.raises(EvalError, match="no frame of the 4 was tracked"):
        run_slam(dark, base.camera, SlamConfig(features="orb"), gt_path=base.groundtruth_path, progress=False)
