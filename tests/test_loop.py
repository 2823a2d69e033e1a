"""Loop closure on its own: the bag-of-words vocabularies, place recognition on real frames, geometric
verification and pose-graph correction on a drifted real trajectory, no false loop along a repeated texture,
and bit-identical reruns.

The maps here are built by a minimal keyframe mapper (:func:`_run`): keyframes at given (possibly drifted)
poses, keypoints with depth become landmarks, and a keypoint matching a landmark of the last three keyframes
in 3D becomes an observation of it. Drift is injected the way visual odometry accumulates it: every
keyframe's pose is the previous *map* pose times the true motion times a small constant error, so after a
correction the chain continues from the corrected pose. The vocabularies were trained on fr1_xyz only; the
real-frame tests run on fr1_rpy, which they never saw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from evo.core.geometry import umeyama_alignment
from scipy.spatial.transform import Rotation

from advslam.errors import SlamError
from advslam.slam.features import FEATURES, make_extractor
from advslam.slam.geometry import backproject, pose_delta, sample_depth, transform, undistort_points
from advslam.slam.geometry import ransac_rigid
from advslam.slam.loop import LoopCloser, apply_correction
from advslam.slam.map import Keyframe, Map
from advslam.slam.matching import match_descriptors
from advslam.slam.posegraph import build_pose_graph, global_bundle_adjustment, solve_pose_graph
from advslam.slam.vocabulary import Vocabulary, l1_score, load_vocabulary, train_vocabulary, vocabulary_path

RPY_HEAD = "data/tum/rgbd_dataset_freiburg1_rpy_head200"
KF_STRIDE = 5  # frames between keyframes (6 Hz, what the tracker inserts on fr1_rpy)
#: an accepted loop must agree with the groundtruth to this (the brief's "no keyframe moved > 5 cm")
MAX_LOOP_ERROR_M, MAX_LOOP_ERROR_DEG = 0.05, 5.0


@dataclass
class View:
    index: int
    rgb: np.ndarray
    depth: np.ndarray
    pose: np.ndarray  #: groundtruth T_wc


@dataclass
class Run:
    map: Map
    closer: LoopCloser
    gt: list[np.ndarray]  #: groundtruth T_wc of each keyframe
    open_loop: list[np.ndarray]  #: the drifted poses with no loop closure
    corrections: list
    max_worsening_m: float  #: largest growth of a keyframe's groundtruth error at any closure
    #: the map just before the first correction: {kf id: T_wc}, {landmark id: (position, observer ids)}
    first_before: tuple | None = None


def _drift(scale: float) -> np.ndarray:
    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(np.deg2rad([0.2, 0.3, 0.1]) * scale).as_matrix()
    E[:3, 3] = np.array([0.004, -0.002, 0.003]) * scale
    return E


def _rel_errors(poses: list[np.ndarray], gt: list[np.ndarray], anchor: int) -> np.ndarray:
    """Position error of each keyframe against groundtruth, both expressed relative to keyframe ``anchor``."""
    Ta, Ga = np.linalg.inv(poses[anchor]), np.linalg.inv(gt[anchor])
    return np.array([np.linalg.norm((Ta @ p)[:3, 3] - (Ga @ g)[:3, 3]) for p, g in zip(poses, gt)])


def _run(views: list[View], camera, features: str, drift: float, closer: LoopCloser | None = None,
         extractor=None) -> Run:
    extractor = extractor or make_extractor(features)
    closer = closer or LoopCloser(features, camera)
    smap, E = Map(), _drift(drift)
    gt = [np.linalg.inv(views[0].pose) @ v.pose for v in views]  # the first keyframe defines the world
    open_loop, corrections, worst, first_before = [gt[0]], [], 0.0, None
    for n, v in enumerate(views):
        if n:
            step = np.linalg.inv(gt[n - 1]) @ gt[n] @ E
            open_loop.append(open_loop[-1] @ step)
            T = smap.keyframes[-1].T_wc @ step
        else:
            T = gt[0].copy()
        feats = extractor(v.rgb)
        uv, z = undistort_points(camera, feats.keypoints), sample_depth(v.depth, feats.keypoints)
        kf = Keyframe(id=n, frame_index=v.index, timestamp=float(n), T_wc=T, features=feats, uv=uv, z=z,
                      landmark_ids=np.full(len(feats), -1, np.int64))
        smap.add_keyframe(kf)
        if n:
            ids, P, D, _ = smap.local_landmarks(smap.keyframes[-4:-1])
            iq, il = match_descriptors(feats.descriptors, D)
            iq, il = iq[z[iq] > 0], il[z[iq] > 0]
            near = np.linalg.norm(transform(T, backproject(camera, uv[iq], z[iq])) - P[il], axis=1) < 0.05
            for a, b in zip(iq[near], il[near]):
                smap.observe(int(ids[b]), kf, int(a))
        new = np.flatnonzero((z > 0) & (kf.landmark_ids < 0))[:600]
        for kp, p in zip(new, transform(T, backproject(camera, uv[new], z[new]))):
            smap.add_landmark(p, feats.descriptors[kp], kf, int(kp))
        cand = closer.add(kf, smap)
        if cand is not None:
            before = _rel_errors([k.T_wc for k in smap.keyframes], gt[:n + 1], cand.match_id)
            corr = closer.close(smap, cand)
            if corr is None:  # the pose graph contradicted the loop
                continue
            if first_before is None:
                first_before = ({k.id: k.T_wc.copy() for k in smap.keyframes},
                                {i: (lm.position.copy(), sorted(lm.observations)) for i, lm in smap.landmarks.items()})
            apply_correction(smap, corr)
            after = _rel_errors([k.T_wc for k in smap.keyframes], gt[:n + 1], cand.match_id)
            worst = max(worst, float(np.max(after - before)))
            corrections.append(corr)
    return Run(smap, closer, gt, open_loop, corrections, worst, first_before)


def _ate(poses: list[np.ndarray], gt: list[np.ndarray]) -> float:
    """Keyframe ATE RMSE after SE(3) alignment (evo's Umeyama)."""
    X, Y = np.array([p[:3, 3] for p in poses]).T, np.array([g[:3, 3] for g in gt]).T
    R, t, _ = umeyama_alignment(X, Y, False)
    return float(np.sqrt(np.mean(np.sum((R @ X + t[:, None] - Y) ** 2, axis=0))))


@pytest.fixture(scope="module")
def rpy(shared):
    from advslam.data.tum import TumSequence

    return TumSequence(shared(RPY_HEAD))


@pytest.fixture(scope="module")
def rpy_views(rpy) -> list[View]:
    return [View(i, f.rgb, f.depth, f.pose) for i in range(0, len(rpy), KF_STRIDE) for f in [rpy[i]]]


@pytest.fixture(scope="module")
def brick_wall():
    """Synthetic keyframes sliding 3 m along the room's brick wall, 1 m from it, never coming back: a repeated
    texture with no revisit (views 1.2 m apart share nothing)."""
    from advslam.data.synth.render import SYNTH_CAMERA, Renderer
    from advslam.data.synth.scene import ROOM

    renderer = Renderer(seed=0, nthreads=1)
    hx = ROOM[0]
    views = []
    for n, y in enumerate(np.linspace(-1.5, 1.5, 30)):
        T = np.eye(4)
        # camera z (forward) = -x world, towards the wall; y (down) = -z world; x (right) = +y world
        T[:3, :3] = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
        T[:3, :3] = T[:3, :3] @ Rotation.from_euler("xy", [3 * np.sin(n / 3), 4 * np.cos(n / 4)], True).as_matrix()
        T[:3, 3] = (-hx + 1.0, y, 1.4 + 0.05 * np.sin(n / 2))
        rgb, z, _ = renderer.render(T)
        views.append(View(n, rgb, np.where(np.isfinite(z), z, 0.0).astype(np.float32), T))
    return SYNTH_CAMERA, views


# ------------------------------------------------------------------------------------------ vocabulary

@pytest.mark.parametrize("features", FEATURES)
def test_shipped_vocabulary_has_provenance(features):
    vocab = load_vocabulary(features)
    prov = vocab.provenance
    assert vocab.features == features and vocab.binary == (features == "orb")
    assert vocab.n_words > 100 and np.all(vocab.idf >= 0)
    assert prov["frames"] and prov["data"] and prov["git_sha"]  # which frames, their checksum, the code
    assert "advslam.slam.vocabulary" in prov["script"]


def test_vocabulary_files_are_small():
    total = sum(vocabulary_path(f).stat().st_size for f in FEATURES)
    assert total < 5 * 2 ** 20


def test_missing_or_mismatched_vocabulary_says_what_to_do(tmp_path):
    with pytest.raises(SlamError, match="Train it with"):
        load_vocabulary("xfeat", tmp_path / "none.npz")
    vocab = load_vocabulary("orb")
    with pytest.raises(SlamError, match="do not fit the orb vocabulary"):
        vocab.bow(np.ones((5, 64), np.float32))


def test_training_is_deterministic_and_idf_follows_document_frequency(tmp_path):
    rng = np.random.default_rng(3)
    sets = [rng.integers(0, 256, (300, 32), dtype=np.uint8) for _ in range(6)]
    a = train_vocabulary(sets, "orb", branching=4, levels=3, seed=1)
    b = Vocabulary.load(train_vocabulary(sets, "orb", branching=4, levels=3, seed=1).save(tmp_path / "v.npz"))
    assert np.array_equal(a.centers, b.centers) and np.array_equal(a.children, b.children)
    assert np.array_equal(a.transform(sets[0]), b.transform(sets[0]))
    df = np.zeros(a.n_words)
    for d in sets:
        df[np.unique(a.transform(d))] += 1
    assert np.allclose(a.idf, np.log(len(sets) / np.maximum(df, 1)))
    bow = a.bow(sets[2])
    assert bow.weights.sum() == pytest.approx(1.0) and l1_score(bow, bow) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------ recognition

def test_real_revisits_are_recognised_and_non_revisits_score_below_the_rule(rpy):
    """fr1_rpy (unseen by the vocabulary): the best bag-of-words match of a later frame is a frame with the same
    view when the groundtruth says the camera came back; when it did not, the best score stays below the
    query's lowest score with its neighbouring keyframes (ORB-SLAM2's candidate floor)."""
    ex, vocab = make_extractor("xfeat"), load_vocabulary("xfeat")
    db = list(range(0, 70, KF_STRIDE))
    queries = list(range(100, len(rpy) - KF_STRIDE, KF_STRIDE))
    frames = sorted(set(db) | {q + d for q in queries for d in (-KF_STRIDE, 0, KF_STRIDE)})
    bows = {i: vocab.bow(ex(rpy[i].rgb).descriptors) for i in frames}
    revisits = non_revisits = 0
    for q in queries:
        scores = {i: l1_score(bows[q], bows[i]) for i in db}
        top = max(scores, key=scores.get)
        deltas = [pose_delta(rpy.poses[i], rpy.poses[q]) for i in db]
        nearest_deg = min(dr for _, dr in deltas)
        if any(dt < 0.05 and dr < 8.0 for dt, dr in deltas):  # the camera is back at a database view
            revisits += 1
            dt, dr = pose_delta(rpy.poses[top], rpy.poses[q])
            # a third of the Kinect's 57 deg field of view: most of the image is the same scene
            assert dt < 0.1 and dr < 20.0, f"frame {q}: best match {top} is {dt:.2f} m / {dr:.1f} deg away"
        elif nearest_deg > 15.0:  # no database view overlaps it much
            non_revisits += 1
            floor = min(l1_score(bows[q], bows[q - KF_STRIDE]), l1_score(bows[q], bows[q + KF_STRIDE]))
            assert scores[top] < floor, f"frame {q}: unrelated frame {top} scores {scores[top]:.3f} >= {floor:.3f}"
    assert revisits >= 3 and non_revisits >= 3  # both cases were exercised


# ------------------------------------------------------------------------------------------ closing loops

@pytest.fixture(scope="module")
def rpy_run(rpy, rpy_views) -> Run:
    return _run(rpy_views, rpy.camera, "orb", drift=1.0)


def test_loop_closes_and_reduces_drift(rpy_run):
    run = rpy_run
    assert run.closer.stats.accepted >= 1 and len(run.closer.log) == run.closer.stats.accepted
    for corr in run.corrections:
        c = corr.candidate
        assert c.n_inliers >= run.closer.min_inliers and c.score >= c.min_score
        # the loop edge agrees with the groundtruth relative pose
        dt, dr = pose_delta(c.T_match_query, np.linalg.inv(run.gt[c.match_id]) @ run.gt[c.query_id])
        assert dt < MAX_LOOP_ERROR_M and dr < MAX_LOOP_ERROR_DEG
    assert run.max_worsening_m < MAX_LOOP_ERROR_M  # no closure pushed a keyframe 5 cm further from the truth
    closed = _ate([kf.T_wc for kf in run.map.keyframes], run.gt)
    assert closed < _ate(run.open_loop, run.gt)


def test_correction_moves_landmarks_with_their_keyframe_and_fuses(rpy_run):
    run = rpy_run
    corr, (poses, landmarks) = run.corrections[0], run.first_before
    c = corr.candidate
    assert np.array_equal(corr.poses[c.match_id], poses[c.match_id])  # the old side is the gauge
    assert pose_delta(corr.poses[c.query_id], c.T_wc)[0] < MAX_LOOP_ERROR_M  # the query lands near the loop
    for lid, (p, obs) in list(landmarks.items())[::50]:
        ref = min(obs)
        M = corr.poses[ref] @ np.linalg.inv(poses[ref])
        assert corr.landmarks[lid] == pytest.approx(M[:3, :3] @ p + M[:3, 3])
    assert corr.fusions or corr.observations
    for old, new in corr.fusions.items():  # a fused landmark is gone, its observations are the loop's
        assert old not in run.map.landmarks or not run.map.landmarks[old].observations.get(c.query_id)
    assert corr.error_after < corr.error_before
    # The covisibility graph kept through the fusions, BA removals and cullings is the one the observations give.
    assert run.map.covisibility_graph() == {kf.id: run.map.covisible(kf) for kf in run.map.keyframes}


def test_no_false_loop_along_a_repeated_texture(brick_wall):
    camera, views = brick_wall
    for features in ("orb", "xfeat"):
        run = _run(views, camera, features, drift=0.5)
        assert run.closer.stats.accepted == 0, run.closer.log
        assert run.closer.stats.queries == len(views)


def test_unrelated_scene_scores_below_the_candidate_rule(rpy_run, brick_wall):
    """Synthetic keyframes against the database of real fr1_rpy keyframes: each scores lower with every real
    keyframe than with its own covisible neighbours, so none would be a loop candidate."""
    camera, views = brick_wall
    wall = _run(views, camera, "orb", drift=0.0)
    checked = 0
    for kf in wall.map.keyframes:
        nb = list(wall.map.neighbours(kf, wall.closer.covisible_min, fallback=False))
        if not nb:
            continue
        floor = min(wall.closer.score(kf.id, k) for k in nb)
        best_real = max(l1_score(wall.closer.bows[kf.id], b) for b in rpy_run.closer.bows.values())
        assert best_real < floor
        checked += 1
    assert checked >= len(views) // 2


def test_reruns_are_bit_identical(rpy, rpy_views, rpy_run):
    again = _run(rpy_views, rpy.camera, "orb", drift=1.0)
    assert again.closer.log == rpy_run.closer.log
    for a, b in zip(again.map.keyframes, rpy_run.map.keyframes):
        assert np.array_equal(a.T_wc, b.T_wc)
    for lid, lm in rpy_run.map.landmarks.items():
        assert np.array_equal(again.map.landmarks[lid].position, lm.position)


# ------------------------------------------------------------------------------------------ pieces

def test_ransac_rigid_recovers_a_transform_among_outliers():
    rng = np.random.default_rng(0)
    src = rng.uniform(-1, 1, (200, 3))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), (0.4, -0.1, 0.2)
    dst = transform(T, src) + rng.normal(0, 0.002, src.shape)
    bad = rng.choice(200, 80, replace=False)
    dst[bad] = rng.uniform(-1, 1, (80, 3))
    est, inl = ransac_rigid(src, dst, 0.01, seed=0)
    assert set(inl) == set(np.setdiff1d(np.arange(200), bad)) - set(
        np.flatnonzero(np.linalg.norm(transform(T, src) - dst, axis=1) >= 0.01))
    dt, dr = pose_delta(est, T)
    assert dt < 0.005 and dr < 0.5


def test_pose_graph_spreads_a_loop_error_and_is_deterministic():
    """A square loop of keyframes whose odometry drifts: with the loop edge the optimum is the truth."""
    n = 12
    truth = [np.eye(4)]
    for k in range(1, n):
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec([0, 2 * np.pi / n, 0]).as_matrix()
        step[:3, 3] = (0.3, 0, 0)
        truth.append(truth[-1] @ step)
    E = _drift(1.0)
    drifted = [truth[0]]
    for k in range(1, n):
        drifted.append(drifted[-1] @ np.linalg.inv(truth[k - 1]) @ truth[k] @ E)
    smap = Map()
    for k, T in enumerate(drifted):
        smap.add_keyframe(Keyframe(k, k, float(k), T, None, np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)))
    loop = (0, n - 1, np.linalg.inv(truth[0]) @ truth[n - 1])
    problem = build_pose_graph(smap, [loop], fixed_kf=0, covis={})
    a, b = solve_pose_graph(problem), solve_pose_graph(problem)
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.poses[0], problem.poses[0]) or pose_delta(a.poses[0], problem.poses[0])[0] < 1e-6
    rms = lambda poses: np.sqrt(np.mean([pose_delta(p, t)[0] ** 2 for p, t in zip(poses, truth)]))  # noqa: E731
    assert rms(a.poses) < rms(drifted)
    # the loop edge is met: the last keyframe sits where the loop says, relative to the first
    assert pose_delta(np.linalg.inv(a.poses[0]) @ a.poses[-1], loop[2])[0] < pose_delta(drifted[-1], truth[-1])[0] / 10
    assert a.error_after < a.error_before


def test_global_bundle_adjustment_is_deterministic(rpy, rpy_views):
    maps = [_run(rpy_views[:8], rpy.camera, "orb", drift=0.3).map for _ in range(2)]
    stats = [global_bundle_adjustment(m, rpy.camera, iterations=5, max_landmarks=300) for m in maps]
    assert stats[0] is not None and stats[0].n_keyframes == 8 and stats[0].error_after < stats[0].error_before
    assert stats[0] == stats[1]
    for a, b in zip(*(m.keyframes for m in maps)):
        assert np.array_equal(a.T_wc, b.T_wc)


def test_loop_closer_refuses_another_front_ends_keyframes(rpy, rpy_views):
    run = _run(rpy_views[:2], rpy.camera, "orb", drift=0.0)
    with pytest.raises(SlamError, match="make the LoopCloser with the tracker's front end"):
        LoopCloser("xfeat", rpy.camera).add(run.map.keyframes[0], run.map)


@pytest.mark.slow
def test_the_full_profile_closes_loops_on_real_frames_and_they_lower_the_error(shared):
    """In the pipeline: the rpy head's camera sweeps back over its start; the full profile closes a loop
    there, and its trajectory ends closer to groundtruth than the same run without loop closure.

    The frames are taken as recorded (``rolling_shutter=False``): rectified (the default), the tracker
    drifts less and closes no loop on this head at all (over its 200 frames the ablation's +loop_closure row
    equals +local_map). The mechanism on real frames is what is tested here; the synthetic loops below test
    it under a global shutter."""
    from advslam.data.tum import TumSequence
    from advslam.slam.config import SlamConfig
    from advslam.slam.run import run_slam

    seq = TumSequence(shared("data/tum/rgbd_dataset_freiburg1_rpy_head200"), max_frames=130)

    def config(**kw):
        return SlamConfig(features="xfeat", rolling_shutter=False, **kw)

    runs = {lc: run_slam(seq, seq.camera, config(use_loop_closure=lc), progress=False) for lc in (True, False)}
    assert runs[True].metrics["n_loop_corrections"] >= 1 and runs[False].metrics["n_loop_corrections"] == 0
    assert runs[True].metrics["ate_rmse_se3_m"] < runs[False].metrics["ate_rmse_se3_m"]
    # A correction moves the map under the tracker: the frames after it still track. (Not "no frame lost":
    # on this head, xfeat drifts 3 cm a frame through the 5-6 deg/frame turn at frames 114-118 either way,
    # and with the loops closed the motion model then refuses frame 119; the closing notes have it.)
    landed = [r.index for r in runs[True].records if "loop correction" in r.reason]
    after = [r for r in runs[True].records if any(0 < r.index - i <= 5 for i in landed)]
    assert landed and after and all(r.tracked for r in after)

    # The default solves the pose graph in the loop worker beside tracking; its correction lands at the
    # keyframe after the one that closed the loop. In line, it lands at that keyframe itself.
    # (The runs part there: the map differs for one keyframe interval, so later loops need not agree.)
    inline = run_slam(seq, seq.camera, config(loop_background=False), progress=False)
    assert inline.metrics["n_loop_corrections"] >= 1
    assert inline.metrics["ate_rmse_se3_m"] < runs[False].metrics["ate_rmse_se3_m"]

    def first_landing(res):
        return next(r.index for r in res.records if "loop correction" in r.reason)

    late, early = first_landing(runs[True]), first_landing(inline)
    assert [k for k in runs[True].keyframe_indices if early < k <= late] == [late]  # the next keyframe
    rerun = run_slam(seq, seq.camera, config(), progress=False)
    np.testing.assert_array_equal(rerun.poses, runs[True].poses)  # bit-identical, the loop worker included


def _spin_sequence(deg_per_frame: float = 2.5, total_deg: float = 410.0):
    """A synthetic sequence that returns to its start: the camera turns once round (and 50 deg on) while it
    circles 15 cm about a point near a corner of the room, so the first frames are seen again only after a
    full turn. The depth carries the Kinect's noise (sigma(z) = 1.425e-3 z^2 m), which gives the drift a loop
    has to remove; the rendered depth alone tracks almost without drift."""
    from advslam.data.synth.render import SYNTH_CAMERA, Renderer
    from advslam.data.tum import Frame

    renderer, rng = Renderer(seed=0), np.random.default_rng(0)
    centre, pitch = np.array([0.9, -0.9, 1.4]), np.deg2rad(-15.0)
    frames = []
    for i in range(int(total_deg / deg_per_frame) + 1):
        yaw = np.deg2rad(deg_per_frame * i)
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = right, np.cross(fwd, right), fwd  # TUM camera: x right, y down, z ahead
        T[:3, 3] = centre + [0.15 * np.cos(yaw), 0.15 * np.sin(yaw), 0.05 * np.sin(3 * yaw)]
        rgb, z, _ = renderer.render(T)
        z = np.where(np.isfinite(z), z, 0.0)
        z = np.where(z > 0, z + rng.normal(0.0, 1.0, z.shape) * 1.425e-3 * z**2, 0.0).astype(np.float32)
        frames.append(Frame(i, i / 30.0, rgb, z, T))
    return frames, SYNTH_CAMERA


@pytest.mark.slow
def test_a_sequence_that_returns_to_its_start_closes_the_loop_and_lowers_the_error(tmp_path):
    from advslam.eval.metrics import write_tum
    from advslam.slam.config import SlamConfig
    from advslam.slam.run import run_slam

    frames, camera = _spin_sequence()
    gt = tmp_path / "groundtruth.txt"
    write_tum(gt, np.array([f.timestamp for f in frames]), [f.pose for f in frames])
    runs = {lc: run_slam(frames, camera, SlamConfig(features="orb", use_loop_closure=lc), gt_path=gt,
                         progress=False) for lc in (True, False)}
    closed, open_ = runs[True], runs[False]
    assert closed.metrics["n_loop_corrections"] == 1 and open_.metrics["n_loop_corrections"] == 0
    landed = [r.index for r in closed.records if "loop correction" in r.reason]
    assert landed[0] * 2.5 > 360  # only once the camera is back where it started
    assert closed.metrics["ate_rmse_se3_m"] < open_.metrics["ate_rmse_se3_m"]
    assert closed.metrics["untracked_pct"] == 0 and closed.metrics["false_tracked_pct"] <= 1.0
