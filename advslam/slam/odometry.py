"""Dense RGB-D odometry refinement with Open3D's tensor pipeline (hybrid photometric + geometric).

Started at the PnP pose it needs only a few Gauss-Newton steps, so it runs on an undistorted, downscaled image
(one ``cv2.remap`` does both) with few pyramid levels: the default (half resolution, 2 levels) costs ~20 ms
on 2 cores where full resolution with Open3D's default pyramid costs ~0.4 s.

The image pyramid is ours (OpenCV): Open3D 0.20's ``Image.pyrdown`` leaves some border pixels of a float image
to whatever its buffer held (about 100 of a 160x120 level differ between calls), which made the photometric
term, and so whole runs, differ between processes.

The Gauss-Newton loop is also ours, over Open3D's one-step kernel (``compute_odometry_result_hybrid``), because
Open3D's multi-scale call redoes every image's preparation at each call: the source's clipped depth, intensity
and vertex map, and the target's Sobel gradients. Here the source's are made once, in :meth:`prepare` (which
the tracker runs a frame ahead, beside tracking), and a target's once, the first time a keyframe is refined
against. The loop, the convergence test and the operations are those of Open3D's ``RGBDOdometryMultiScaleHybrid``,
so a refinement gives the same bits as Open3D's own call (``tests/test_odometry.py``).

ORB-SLAM2: none; it is feature-only, as this project's ``orbslam2`` profile is. Profile ``full`` refines each
feature pose with this odometry and lets it vote in the LOST decision (:mod:`advslam.slam.state`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from advslam.data.camera import Camera
from advslam.errors import SlamError
from advslam.slam.geometry import DEPTH_MAX, DEPTH_MIN

logger = logging.getLogger(__name__)


@dataclass
class OdometryResult:
    ok: bool
    T_target_source: np.ndarray  #: maps source-camera points into the target camera
    fitness: float  #: fraction of pixels with a valid correspondence
    inlier_rmse: float


class PreparedLevel:
    """One pyramid level of a frame, in the forms Open3D's hybrid kernel takes: ``color`` (3-channel float
    intensity) and ``depth`` (metres, 0: none) as given; the clipped depth, the intensity and the vertex map
    the frame needs as a source; the gradients it needs as a target, made on first use."""

    def __init__(self, o3d, color, depth, K_t):
        self.color, self.depth = color, depth
        nan = float("nan")
        # Open3D's RGBDOdometryMultiScale: ClipTransform(depth_scale 1, 0, depth_max, NaN), then RGBToGray.
        self.depth_clipped = depth.clip_transform(1.0, 0.0, DEPTH_MAX, nan)
        self.intensity = color.rgb_to_gray().to(o3d.core.float32)
        self.vertex_map = self.depth_clipped.create_vertex_map(K_t, nan).as_tensor()

    @cached_property
    def gradients(self) -> tuple:
        """(depth dx, depth dy, intensity dx, intensity dy): Open3D's FilterSobel of the target."""
        ddx, ddy = self.depth_clipped.filter_sobel()
        idx, idy = self.intensity.filter_sobel()
        return ddx.as_tensor(), ddy.as_tensor(), idx.as_tensor(), idy.as_tensor()


class RgbdOdometry:
    """``prepare(rgb, depth)`` once per frame, then ``refine(source, target, init)``."""

    def __init__(self, camera: Camera, scale: float = 0.5, iterations: tuple[int, ...] = (6, 4),
                 depth_outlier_trunc: float = 0.07, depth_huber_delta: float = 0.05,
                 intensity_huber_delta: float = 0.1, min_fitness: float = 0.3, threads: int | None = None):
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.OD = o3d.t.pipelines.odometry
        self.camera = camera
        self.iterations = tuple(int(i) for i in iterations)  # finest level first (Open3D's order)
        self.min_fitness = min_fitness
        if not self.iterations or min(self.iterations) < 1 or not 0 < scale <= 1:
            raise SlamError(f"dense odometry: iterations {iterations} and scale {scale}: give one iteration "
                            "count >= 1 per pyramid level (finest first) and a scale in (0, 1]")
        # Level 0 is the downscaled, undistorted image; each next level is cv2.pyrDown of the one before for
        # the intensity (Gaussian, then the even pixels: pixel x of level l+1 is pixel 2x of level l, so its
        # intrinsics are K / 2), and the depth sampled (nearest: it never blends across a depth edge) on that
        # same grid.
        self.levels = []
        w, h = int(round(camera.width * scale)), int(round(camera.height * scale))
        sx, sy = w / camera.width, h / camera.height  # pixel centres: x' = (x + 0.5) * s - 0.5
        K = np.array([[camera.fx * sx, 0, (camera.cx + 0.5) * sx - 0.5],
                      [0, camera.fy * sy, (camera.cy + 0.5) * sy - 0.5], [0, 0, 1.0]])
        for lvl in range(len(self.iterations)):
            if lvl:
                w, h, K = (w + 1) // 2, (h + 1) // 2, np.diag([0.5, 0.5, 1.0]) @ K
            maps = cv2.initUndistortRectifyMap(camera.K, camera.dist_coeffs, None, K, (w, h), cv2.CV_16SC2)
            self.levels.append({"size": (w, h), "K": K, "maps": maps, "K_t": o3c.Tensor(K, o3c.float64),
                                "criteria": self.OD.OdometryConvergenceCriteria(self.iterations[lvl])})
        self._params = self.OD.OdometryLossParams(depth_outlier_trunc, depth_huber_delta, intensity_huber_delta)
        self.scale = scale
        #: Open3D threads for a refinement; 1 makes it bit-reproducible (its parallel reductions sum in
        #: whatever order the threads finish, which moves a pose by ~1e-6 m run to run). None: Open3D's default.
        self.threads = threads

    @property
    def work(self) -> int:
        """Iteration budget of one refinement (a deterministic work count)."""
        return int(sum(self.iterations))

    def prepare(self, rgb: np.ndarray, depth: np.ndarray, omega: np.ndarray | None = None) -> list[PreparedLevel]:
        """A frame's pyramid of undistorted, downscaled images, finest first, prepared as a source. ``omega``:
        the camera's angular velocity (rad/s) while a rolling shutter read the frame, to rectify it to a global
        shutter (:mod:`advslam.slam.shutter`); None: as recorded."""
        if omega is not None:
            from advslam.slam.shutter import RectifyingMap

            for level in self.levels:
                if "shutter" not in level:
                    level["shutter"] = RectifyingMap(self.camera, level["K"], level["size"])
            maps = [level["shutter"].maps(omega) for level in self.levels]
        else:
            maps = [level["maps"] for level in self.levels]
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if self.scale < 1.0:
            # Pre-blur so the remap's bilinear sampling does not alias when it downsamples.
            gray = cv2.GaussianBlur(gray, (3, 3), 0)
        g = cv2.remap(gray, *maps[0], cv2.INTER_LINEAR).astype(np.float32) * np.float32(1 / 255)
        Image = self._o3d.t.geometry.Image
        pyramid = []
        for lvl, level in enumerate(self.levels):
            if lvl:
                g = cv2.pyrDown(g, dstsize=level["size"])
            d = cv2.remap(depth, *maps[lvl], cv2.INTER_NEAREST)
            d[(d < DEPTH_MIN) | (d > DEPTH_MAX)] = 0.0
            # Open3D's hybrid term wants a 3-channel float colour image (it converts to intensity itself).
            g3 = np.ascontiguousarray(np.repeat(g[..., None], 3, axis=2))
            pyramid.append(PreparedLevel(self._o3d, Image(self._o3c.Tensor(g3)),
                                         Image(self._o3c.Tensor(np.ascontiguousarray(d))), level["K_t"]))
        return pyramid

    def refine(self, source: list, target: list, init_T_target_source: np.ndarray) -> OdometryResult:
        utility = self._o3d.utility
        before = utility.get_max_threads()
        if self.threads is not None:
            utility.set_max_threads(self.threads)
        T = self._o3c.Tensor(np.asarray(init_T_target_source, np.float64))
        p = self._params
        loss = (p.depth_outlier_trunc, p.depth_huber_delta, p.intensity_huber_delta)
        try:
            for lvl in reversed(range(len(self.levels))):  # coarse to fine, as Open3D's own multi-scale loop
                src, tgt, crit = source[lvl], target[lvl], self.levels[lvl]["criteria"]
                images = (src.depth_clipped.as_tensor(), tgt.depth_clipped.as_tensor(), src.intensity.as_tensor(),
                          tgt.intensity.as_tensor(), *tgt.gradients, src.vertex_map, self.levels[lvl]["K_t"])
                fitness, rmse = 1.0, 0.0  # Open3D's start values: the first step never counts as converged
                for _ in range(crit.max_iteration):
                    step = self.OD.compute_odometry_result_hybrid(*images, T, *loss)
                    T = step.transformation @ T  # Open3D's Matmul, as in its loop
                    if rmse > 0 and fitness > 0 and abs(fitness - step.fitness) / fitness < crit.relative_fitness \
                            and abs(rmse - step.inlier_rmse) / rmse < crit.relative_rmse:
                        break  # Open3D's early exit: the result keeps the previous step's fitness and RMSE
                    fitness, rmse = step.fitness, step.inlier_rmse
        except RuntimeError as exc:  # Open3D raises when no pixel has a valid correspondence
            logger.debug("odometry failed: %s", exc)
            return OdometryResult(False, np.asarray(init_T_target_source), 0.0, float("inf"))
        finally:
            if self.threads is not None:
                utility.set_max_threads(before)
        T = T.numpy().astype(np.float64)
        ok = bool(np.all(np.isfinite(T))) and fitness >= self.min_fitness
        return OdometryResult(ok, T, float(fitness), float(rmse))
