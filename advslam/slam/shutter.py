"""Rolling-shutter compensation: a frame's keypoints and odometry image as a global shutter would have seen them.

A CMOS colour camera with a rolling shutter exposes its rows one after another over the readout time
(:attr:`advslam.data.camera.Camera.readout_s`). While the camera turns, row ``v`` sees the scene from the
orientation it had ``(v - h/2) / h * readout`` after the frame's timestamp (its middle row's time), and no
single pose explains the whole image: on the fr1_rpy head (60 deg/s on average, 171 at most) a 30 ms readout
shears the rows by up to +-16 px about the middle one. ``benchmarks/rolling_shutter.py`` rectifies the frames
with the groundtruth's angular velocity and measures what this costs the tracker.

Here the angular velocity is the tracker's own, the constant-velocity model's rate (ORB-SLAM2's motion model,
:meth:`advslam.slam.tracking.Tracking.set_velocity`), so compensation needs no groundtruth and no gyroscope; a
frame without a rate (the first, or right after a loss or relocalisation) is used as recorded. Only the
rotation is undone: the camera's translation over 15 ms is millimetres. Every point keeps the depth the
sensor gave it, as the Kinect registers its depth image to the colour camera's pixels.

ORB-SLAM2: none; it takes every frame as a global shutter's (as ``rolling_shutter=False`` does here).
"""

from __future__ import annotations

import cv2
import numpy as np

from advslam.data.camera import Camera


def row_time(camera: Camera, v: np.ndarray) -> np.ndarray:
    """Exposure time (s) of distorted image row ``v`` relative to the frame's timestamp (its middle row)."""
    return (np.asarray(v, np.float64) - camera.height / 2) / camera.height * camera.readout_s


def _turn(x: np.ndarray, y: np.ndarray, dt: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised image coordinates of the rays (x, y, 1) turned by ``exp(dt [omega]x)``, each by its own
    ``dt`` (Rodrigues' formula, vectorised: a ray seen ``dt`` s after the timestamp, expressed at it)."""
    rate = float(np.linalg.norm(omega))
    if rate == 0.0:
        return np.asarray(x, np.float64), np.asarray(y, np.float64)
    kx, ky, kz = (float(w) / rate for w in omega)
    theta = np.asarray(dt, np.float64) * rate
    c, s = np.cos(theta), np.sin(theta)
    dot = (kx * x + ky * y + kz) * (1 - c)
    rx = x * c + (ky - kz * y) * s + kx * dot  # r cos + (k x r) sin + k (k . r)(1 - cos)
    ry = y * c + (kz * x - kx) * s + ky * dot
    rz = c + (kx * y - ky * x) * s + kz * dot
    return rx / rz, ry / rz


def rectify_keypoints(camera: Camera, uv: np.ndarray, rows: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Undistorted pixels ``uv`` (N, 2) of keypoints found on distorted rows ``rows`` (N,), moved to where a
    global shutter at the frame's timestamp would have seen them, the camera turning at ``omega`` (rad/s,
    camera frame)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    x = (uv[:, 0] - camera.cx) / camera.fx
    y = (uv[:, 1] - camera.cy) / camera.fy
    xg, yg = _turn(x, y, row_time(camera, rows), omega)
    return np.column_stack([xg * camera.fx + camera.cx, yg * camera.fy + camera.cy])


def _distort(camera: Camera, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of normalised coordinates through the camera's lens (OpenCV's radial-tangential model, as
    ``cv2.projectPoints``; written out so a whole image's map costs vector arithmetic, not a call per point)."""
    k1, k2, p1, p2, k3 = camera.dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd * camera.fx + camera.cx, yd * camera.fy + camera.cy


class RectifyingMap:
    """``cv2.remap`` maps from a recorded (distorted, rolling-shutter) image to an undistorted, global-shutter
    one of intrinsics ``K`` and ``size`` (the dense odometry's pyramid level).

    A map is the still camera's undistortion (OpenCV's, exact, made once) plus the shutter's displacement,
    which is smooth (a small rotation through the lens): it is computed exactly on a coarse grid, every
    ``step`` pixels and one cell beyond each edge, and ``cv2.resize`` interpolates the rest (bilinear, in
    float). At 320x240 and 180 deg/s that is within 0.001 px of the exact map at the median and 0.06 px
    20 px in from the border (0.3 px at the very corner, whose ray the lens bends off the sensor), for 0.3 ms
    a frame instead of 15 (``tests/test_shutter.py``): a frame's tracking waits for it."""

    def __init__(self, camera: Camera, K: np.ndarray, size: tuple[int, int], step: int = 4) -> None:
        w, h = size
        self.camera, self.size, self.step = camera, (w, h), step
        self.base = cv2.initUndistortRectifyMap(camera.K, camera.dist_coeffs, None, K, (w, h), cv2.CV_32FC1)
        # cv2.resize samples cell j at fine pixel j * step + (step - 1) / 2; one cell of margin on every side
        # keeps every fine pixel between samples (no clamped extrapolation at the borders).
        self._n = (-(-w // step) + 2, -(-h // step) + 2)
        gx = (np.arange(self._n[0]) - 1) * step + (step - 1) / 2
        gy = (np.arange(self._n[1]) - 1) * step + (step - 1) / 2
        u, v = np.meshgrid(gx, gy)
        self.x = (u - K[0, 2]) / K[0, 0]
        self.y = (v - K[1, 2]) / K[1, 1]
        self.still = _distort(camera, self.x, self.y)  # each sample's recorded pixel when still

    def maps(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Float maps (x, y) for ``cv2.remap`` of a frame whose camera turned at ``omega`` (rad/s): the output
        ray r comes from the recorded ray ``exp(-dt [omega]x) r``, dt the time of the recorded row it lands
        on: three fixed-point steps from the still camera's row (each cuts the row's error about tenfold; at
        150 deg/s about two axes three leave 0.02 px, two 0.2)."""
        rows = self.still[1]
        for _ in range(3):
            xs, ys = _turn(self.x, self.y, -row_time(self.camera, rows), omega)
            mx, rows = _distort(self.camera, xs, ys)
        (w, h), s = self.size, self.step
        full = (self._n[0] * s, self._n[1] * s)
        shift = (cv2.resize((m - m0).astype(np.float32), full, interpolation=cv2.INTER_LINEAR)[s:s + h, s:s + w]
                 for m, m0 in zip((mx, rows), self.still))
        return tuple(b + d for b, d in zip(self.base, shift))
