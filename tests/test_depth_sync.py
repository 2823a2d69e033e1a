"""The depth re-rendering of benchmarks/depth_sync.py (the RGB-depth offset oracle)."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from depth_sync import warp_depth  # noqa: E402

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
