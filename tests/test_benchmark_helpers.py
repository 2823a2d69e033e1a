"""The helpers of the benchmarks: depth_sync.py's depth re-rendering (the RGB-depth offset oracle) and
slam_accuracy.py's forward-then-backward revisit."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from depth_sync import warp_depth  # noqa: E402
from slam_accuracy import revisit  # noqa: E402

from advslam.data.tum import Frame, read_groundtruth  # noqa: E402

K = np.array([[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1.0]])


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
