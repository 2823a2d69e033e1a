"""The helpers of the benchmarks: depth_sync.py's depth re-rendering (the RGB-depth offset oracle),
rolling_shutter.py's rectification (the rolling-shutter oracle), slam_accuracy.py's forward-then-backward
revisit and ate_alignment.py's two alignments."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from ate_alignment import conditioning, orientation_alignment  # noqa: E402
from depth_sync import warp_depth  # noqa: E402
from rolling_shutter import angular_velocity, rectify_maps  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from slam_accuracy import revisit  # noqa: E402

from advslam.data.tum import Frame, read_groundtruth  # noqa: E402
from advslam.eval.metrics import write_tum  # noqa: E402

K = np.array([[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1.0]])
DIST = np.array([0.2624, -0.9531, -0.0054, 0.0026, 1.1633])  # fr1's lens: the warps must undo it exactly


def _plane(z: float = 2.0) -> np.ndarray:
    d = np.full((480, 640), z, np.float32)
    d[:40] = 0.0  # a band without depth stays without depth
    return d


def test_identity_keeps_the_depth():
    d = _plane()
    np.testing.assert_array_equal(warp_depth(d, K, np.eye(4)), d)


def test_moving_towards_a_wall_shortens_its_depth():
    T_cd = np.eye(4)
    T_cd[2, 3] = -0.1  # the colour camera sits 10 cm in front of the depth camera
    w = warp_depth(_plane(2.0), K, T_cd)
    centre = w[200:300, 270:370]
    # A forward splat leaves holes where the view is magnified (here 5 %): pixels without depth, never wrong ones
    valid = centre > 0
    assert valid.mean() > 0.85
    np.testing.assert_allclose(centre[valid], 1.9, atol=1e-5)


def test_a_rotation_shifts_the_image_by_f_times_the_angle():
    d = np.zeros((480, 640), np.float32)
    d[:, 300:340] = 2.0  # a vertical stripe of depth
    a = np.deg2rad(1.0)
    T_cd = np.eye(4)
    T_cd[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]  # about the y axis
    cols = np.flatnonzero((warp_depth(d, K, T_cd)[255] > 0))
    shift = cols.mean() - 319.5
    assert abs(shift - K[0, 0] * np.tan(a)) < 1.5  # ~9 px to the right


def test_revisit_plays_forward_then_backward_with_its_groundtruth(tmp_path):
    def pose(x):
        T = np.eye(4)
        T[0, 3] = x
        return T

    frames = [Frame(index=i, timestamp=100.0 + i / 30, rgb=np.full((2, 2, 3), i, np.uint8),
                    depth=np.ones((2, 2), np.float32), pose=None if i == 1 else pose(0.1 * i)) for i in range(3)]
    out, gt = revisit(frames, tmp_path, "seq")
    assert [int(f.rgb[0, 0, 0]) for f in out] == [0, 1, 2, 1, 0]
    assert [f.index for f in out] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(np.diff([f.timestamp for f in out]), 1 / 30)
    ts, poses = read_groundtruth(gt)
    np.testing.assert_allclose(ts, [out[k].timestamp for k in (0, 2, 4)])  # the frame without a pose has none
    np.testing.assert_allclose(poses[:, 0], [0.0, 0.2, 0.0], atol=1e-9)


def _turning_in_place(n: int = 120) -> list[np.ndarray]:
    """A camera turning +-40 deg about a vertical axis 5 cm behind it: fr1_rpy's kind of motion."""
    out = []
    for a in np.deg2rad(40) * np.sin(np.linspace(0, 4 * np.pi, n)):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("y", a).as_matrix()
        T[:3, 3] = T[:3, :3] @ [0, 0, 0.05] + [1.0, 0.5, 1.5]
        out.append(T)
    return out


def test_orientation_alignment_recovers_a_rotation_of_the_whole_trajectory():
    R0 = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    R_gt = np.array([T[:3, :3] for T in _turning_in_place()])
    np.testing.assert_allclose(orientation_alignment(R_gt, np.einsum("ij,njk->nik", R0.T, R_gt)), R0, atol=1e-12)


def test_orientation_alignment_is_the_least_squares_rotation_of_noisy_orientations():
    R_gt = np.array([T[:3, :3] for T in _turning_in_place()])
    noise = Rotation.from_rotvec(np.random.default_rng(1).normal(0, 0.05, (len(R_gt), 3))).as_matrix()
    R_est = np.einsum("nij,njk->nik", noise, R_gt)  # each orientation off by ~5 deg its own way

    def cost(R):
        return float(((R_gt - np.einsum("ij,njk->nik", R, R_est)) ** 2).sum())

    R = orientation_alignment(R_gt, R_est)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    for rv in np.random.default_rng(2).normal(0, 0.01, (20, 3)):  # every nearby rotation costs more
        assert cost(Rotation.from_rotvec(rv).as_matrix() @ R) > cost(R)


def test_both_alignments_undo_a_rigid_motion_and_the_position_fit_spends_rotation_on_noise(tmp_path):
    gt = _turning_in_place()
    ts = 100.0 + np.arange(len(gt)) / 30
    write_tum(tmp_path / "gt.txt", ts, gt)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = Rotation.from_rotvec([0.1, 0.7, -0.2]).as_matrix(), [0.3, -0.2, 0.1]
    write_tum(tmp_path / "rigid.txt", ts, [M @ T for T in gt])
    m = conditioning(str(tmp_path / "gt.txt"), str(tmp_path / "rigid.txt"))
    assert m["frames"] == len(gt)
    for k in ("ate_rmse_se3_m", "ate_orientation_aligned_m", "rpe_frame_mm"):
        assert m[k] < 1e-6, k
    for k in ("orientation_after_ate_deg", "orientation_aligned_deg", "rpe_frame_deg"):
        assert m[k] < 1e-3, k

    # Exact orientations, 1 cm of noise on positions that span only ~7 cm: the position fit is the better
    # one for positions (Umeyama's optimum), and pays for it by turning the orientations away.
    rng = np.random.default_rng(0)
    noisy = []
    for T in gt:
        T = T.copy()
        T[:3, 3] += rng.normal(0, 0.01, 3)
        noisy.append(M @ T)
    write_tum(tmp_path / "noisy.txt", ts, noisy)
    m = conditioning(str(tmp_path / "gt.txt"), str(tmp_path / "noisy.txt"))
    assert m["orientation_aligned_deg"] < 1e-3
    assert m["ate_rmse_se3_m"] <= m["ate_orientation_aligned_m"]
    assert m["orientation_after_ate_deg"] > 1.0


def test_a_still_camera_needs_no_rolling_shutter_rectification():
    mx, my = rectify_maps(K, DIST, (640, 480), np.zeros(3), 0.03)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    np.testing.assert_allclose(mx, u, atol=1e-3)
    np.testing.assert_allclose(my, v, atol=1e-3)


def test_a_panning_camera_shears_its_rows_about_the_middle_one():
    omega, readout = np.array([0.0, np.deg2rad(120), 0.0]), 0.03  # 120 deg/s about the vertical axis
    mx, my = rectify_maps(K, DIST, (640, 480), omega, readout)
    # Row v was exposed (v - 240) / 480 * 30 ms after the timestamp: the first row 15 ms before it, when the
    # camera pointed fx * 15 ms * omega = 16 px the other way; the middle row is the timestamp's.
    shift = K[0, 0] * readout / 2 * omega[1]
    assert abs(mx[240, 320] - 320) < 0.05
    assert abs((mx[0, 320] - 320) - shift) < 0.1 * shift
    assert abs((mx[479, 320] - 320) + shift) < 0.1 * shift
    np.testing.assert_allclose(my[:, 320], np.arange(480), atol=0.2)  # a pan moves pixels along their rows


def test_angular_velocity_is_the_relative_rotation_over_the_time():
    T_a = np.eye(4)
    T_a[:3, :3] = Rotation.from_rotvec([0.2, -0.1, 0.4]).as_matrix()
    T_b = T_a.copy()
    T_b[:3, :3] = T_a[:3, :3] @ Rotation.from_rotvec([0.0, 0.02, 0.0]).as_matrix()  # turned in its own frame
    np.testing.assert_allclose(angular_velocity(T_a, T_b, 0.01), [0.0, 2.0, 0.0], atol=1e-9)
