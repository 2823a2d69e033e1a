"""Rolling-shutter compensation (advslam.slam.shutter): the row times, the keypoints' and the odometry image's
rectification, and the tracker's use of them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from advslam.data.camera import CAMERAS, Camera
from advslam.slam.geometry import undistort_points
from advslam.slam.shutter import RectifyingMap, rectify_keypoints, row_time

FR1 = CAMERAS["freiburg1"]
PAN = np.array([0.0, np.deg2rad(120), 0.0])  # 120 deg/s about the camera's vertical axis


def _bilinear(m: np.ndarray, u: float, v: float) -> float:
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    a, b = u - u0, v - v0
    return float((1 - a) * (1 - b) * m[v0, u0] + a * (1 - b) * m[v0, u0 + 1] + (1 - a) * b * m[v0 + 1, u0]
                 + a * b * m[v0 + 1, u0 + 1])


def test_the_middle_row_is_the_timestamp_and_the_rows_span_the_readout():
    t = row_time(FR1, np.array([0.0, 240.0, 480.0]))
    np.testing.assert_allclose(t, [-FR1.readout_s / 2, 0.0, FR1.readout_s / 2])
    assert FR1.readout_s > 0 and CAMERAS["freiburg3"].readout_s == 0  # a sensor of unknown readout: global


def test_a_global_shutter_or_a_still_camera_leaves_keypoints_alone():
    uv = np.array([[10.0, 5.0], [320.0, 240.0], [600.0, 470.0]])
    glob = dataclasses.replace(FR1, readout_s=0.0)
    np.testing.assert_array_equal(rectify_keypoints(glob, uv, uv[:, 1], PAN), uv)
    np.testing.assert_array_equal(rectify_keypoints(FR1, uv, uv[:, 1], np.zeros(3)), uv)


def test_a_pan_moves_each_row_by_the_turn_since_the_timestamp():
    # Row 0 was read readout/2 before the timestamp: by then the camera had turned fx * readout/2 * omega
    # (16 px) less far, so a global shutter at the timestamp sees that row's points 16 px further left.
    uv = np.array([[320.0, 0.0], [320.0, 240.0], [320.0, 480.0]])
    out = rectify_keypoints(FR1, uv, uv[:, 1], PAN)
    shift = FR1.fx * FR1.readout_s / 2 * PAN[1]
    np.testing.assert_allclose(out[:, 0] - 320.0, [-shift, 0.0, shift], rtol=0.02, atol=1e-9)
    np.testing.assert_allclose(out[:, 1], uv[:, 1], atol=0.5)


@pytest.mark.parametrize("omega", [PAN, np.deg2rad([90.0, -60.0, 150.0])])
def test_the_odometry_map_takes_each_rectified_keypoint_back_to_its_recorded_pixel(omega):
    """The two halves agree: a recorded pixel, rectified as a keypoint, is where the odometry's rectified image
    shows it (its map at that pixel points back to the recorded one), lens distortion included."""
    maps = RectifyingMap(FR1, FR1.K, (FR1.width, FR1.height)).maps(omega)
    rng = np.random.default_rng(0)
    raw = np.column_stack([rng.uniform(60, 580, 40), rng.uniform(60, 420, 40)])
    rect = rectify_keypoints(FR1, undistort_points(FR1, raw), raw[:, 1], omega)
    back = np.array([[_bilinear(maps[0], u, v), _bilinear(maps[1], u, v)] for u, v in rect])
    np.testing.assert_allclose(back, raw, atol=0.1)


def test_the_interpolated_odometry_map_is_the_exact_one():
    K = np.array([[258.65, 0, 159.05], [0, 258.25, 127.4], [0, 0, 1.0]])  # the odometry's half-size level
    for omega in (np.deg2rad([0.0, 180.0, 0.0]), np.deg2rad([90.0, -60.0, 150.0])):
        exact = RectifyingMap(FR1, K, (320, 240), step=1).maps(omega)
        for m, e in zip(RectifyingMap(FR1, K, (320, 240)).maps(omega), exact):
            err = np.abs(m - e)
            assert np.median(err) < 0.005 and err[20:-20, 20:-20].max() < 0.1, (np.median(err), err.max())


def test_the_odometry_map_of_a_still_camera_is_the_undistortion():
    import cv2

    K = np.array([[258.65, 0, 159.05], [0, 258.25, 127.4], [0, 0, 1.0]])  # the odometry's half-size level
    mx, my = RectifyingMap(FR1, K, (320, 240)).maps(np.zeros(3))
    ux, uy = cv2.initUndistortRectifyMap(FR1.K, FR1.dist_coeffs, None, K, (320, 240), cv2.CV_32FC1)
    np.testing.assert_allclose(mx, ux, atol=1e-3)
    np.testing.assert_allclose(my, uy, atol=1e-3)


def test_camera_json_keeps_the_readout_and_omits_a_global_shutter():
    assert Camera.from_dict(FR1.to_dict()) == FR1
    glob = dataclasses.replace(FR1, readout_s=0.0)
    assert "readout_s" not in glob.to_dict() and Camera.from_dict(glob.to_dict()) == glob


def test_the_tracker_rectifies_keypoints_once_it_has_a_rate(xyz_head):
    """The first keyframe (no motion model yet) keeps its keypoints as recorded; later ones, inserted while
    the camera turns, have them moved by at most a few pixels on the slow fr1_xyz head; with a global
    shutter every keyframe keeps them as recorded."""
    from advslam.data.tum import TumSequence
    from advslam.slam.config import SlamConfig
    from advslam.slam.system import Slam

    frames = list(TumSequence(xyz_head, max_frames=30))
    for camera in (FR1, dataclasses.replace(FR1, readout_s=0.0)):
        slam = Slam(camera, SlamConfig(features="orb"))
        for f in frames:
            slam.process(f)
        kfs = slam.map.keyframes
        assert len(kfs) >= 2
        moved = [float(np.abs(kf.uv - undistort_points(camera, kf.features.keypoints)).max()) for kf in kfs]
        assert moved[0] == 0.0
        if camera.readout_s:
            assert all(0.0 < m < 10.0 for m in moved[1:]), moved
        else:
            assert moved == [0.0] * len(kfs)
