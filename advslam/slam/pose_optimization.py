"""Motion-only pose optimisation, ORB-SLAM2's ``Optimizer::PoseOptimization``, with scipy's robust least squares.

The stereo reprojection error of RGB-D observations (``u``, ``v`` and the virtual right coordinate
``u - bf / z``, as in :mod:`advslam.slam.ba`), each in units of its keypoint's sigma (the pyramid level's scale
factor: ORB's 1.2 ** octave; 1 px for single-scale front ends), a Huber kernel at the 95 % chi-square gate,
and rounds that reclassify every correspondence as inlier or outlier by that gate and re-optimise on the
inliers. Departs from ORB-SLAM2 in the solver (scipy's trust-region least squares instead of g2o's
Levenberg-Marquardt), not in the cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from advslam.data.camera import Camera
from advslam.slam.ba import BF
from advslam.slam.geometry import DEPTH_MIN

#: 95 % chi-square quantiles for 3 (stereo: u, v, u_R) and 2 (no depth: u, v) degrees of freedom: ORB-SLAM2's
#: inlier gates, in units of the keypoint's pixel sigma.
CHI2_STEREO, CHI2_MONO = 7.815, 5.991


@dataclass
class PoseFit:
    T_wc: np.ndarray
    inliers: np.ndarray  #: indices into the correspondences
    rmse_px: float  #: RMS reprojection error per residual component over the inliers (pixels)
    iterations: int  #: residual evaluations (a deterministic work count)


def _transform(x: np.ndarray, pc0: np.ndarray) -> np.ndarray:
    """``pc0`` moved by the left increment ``x`` (rotation vector, translation)."""
    return Rotation.from_rotvec(x[:3]).apply(pc0) + x[3:]


def _residuals(pc: np.ndarray, obs: np.ndarray, stereo: np.ndarray, K: tuple) -> np.ndarray:
    """(u, v, u_R) reprojection residuals, (N, 3), of camera-frame points ``pc``."""
    fx, fy, cx, cy = K
    z = np.maximum(pc[:, 2], 1e-3)  # behind the camera: a large residual, classified an outlier below
    u = fx * pc[:, 0] / z + cx
    r = np.empty((len(pc), 3))
    r[:, 0] = u - obs[:, 0]
    r[:, 1] = (fy * pc[:, 1] / z + cy) - obs[:, 1]
    r[:, 2] = np.where(stereo, (u - BF / z) - obs[:, 2], 0.0)
    return r


def _jacobian(pc: np.ndarray, stereo: np.ndarray, K: tuple) -> np.ndarray:
    """d residual / d (rotation vector, translation), (3N, 6), of camera-frame points ``pc``; the rotation part
    is that of a left increment (``-[p]x``), exact at ``x = 0`` and close for the few-degree steps taken here.
    Each row's derivative a by the point is (a_X, 0, a_Z) for u and u_R and (0, a_Y, a_Z) for v; by the
    rotation it is a (-[p]x) = p x a, written out without the products with a's zero."""
    fx, fy, _, _ = K
    X, Y, Zp = pc[:, 0], pc[:, 1], pc[:, 2]
    Z = np.maximum(Zp, 1e-3)
    ux, uz = fx / Z, -fx * X / Z ** 2
    vy, vz = fy / Z, -fy * Y / Z ** 2
    rz = uz + BF / Z ** 2
    J = np.zeros((len(pc), 3, 6))
    for row, az in ((0, uz), (2, rz)):  # u and u_R: a = (ux, 0, az)
        J[:, row, 0], J[:, row, 1], J[:, row, 2] = Y * az, Zp * ux - X * az, -(Y * ux)
        J[:, row, 3], J[:, row, 5] = ux, az
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = Y * vz - Zp * vy, -(X * vz), X * vy  # v: a = (0, vy, vz)
    J[:, 1, 4], J[:, 1, 5] = vy, vz
    J[~stereo, 2] = 0.0
    return J.reshape(-1, 6)


class _PoseProblem:
    """The residuals and Jacobian of one optimisation round for scipy: least_squares asks for both at each
    accepted step, so the moved points of the last ``x`` are kept rather than computed twice."""

    def __init__(self, pc0: np.ndarray, obs: np.ndarray, stereo: np.ndarray, sig: np.ndarray, K: tuple):
        self.pc0, self.obs, self.stereo, self.K = pc0, obs, stereo, K
        self.s_r, self.s_j = sig, np.repeat(sig, 3, axis=0)
        self._x, self._pc = None, None

    def _moved(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key != self._x:
            self._x, self._pc = key, _transform(x, self.pc0)
        return self._pc

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return (_residuals(self._moved(x), self.obs, self.stereo, self.K) / self.s_r).ravel()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return _jacobian(self._moved(x), self.stereo, self.K) / self.s_j


def optimize_pose(camera: Camera, T_wc: np.ndarray, points: np.ndarray, uv: np.ndarray, z: np.ndarray,
                  rounds: int = 2, max_nfev: int = 10, sigma_px: float | np.ndarray = 1.0) -> PoseFit:
    """Motion-only refinement of ``T_wc`` from world ``points`` seen at undistorted pixels ``uv`` with depth
    ``z`` (0: none). Each round optimises the current inliers with a Huber loss (scipy ``least_squares``,
    trust-region reflective, left-multiplied rotation-vector/translation increments on ``T_cw``) and then
    reclassifies all correspondences by the chi-square gate. ``sigma_px``: the keypoints' pixel sigma, one
    for all or one each (a pyramid level's scale factor): residuals are in sigmas, the gate scales with its
    square, and ``rmse_px`` is in sigmas too (pixels when every sigma is 1)."""
    T_cw = np.linalg.inv(T_wc)
    pc0_all = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    stereo = z > 0
    obs = np.column_stack([uv, np.where(stereo, uv[:, 0] - BF / np.where(stereo, z, 1.0), 0.0)])
    # One sigma per correspondence (a scalar broadcast: dividing by 1.0 leaves every bit as it was).
    sig = np.broadcast_to(np.asarray(sigma_px, np.float64), (len(points),))[:, None]
    gate = np.where(stereo, CHI2_STEREO, CHI2_MONO) * sig[:, 0] ** 2
    K = (camera.fx, camera.fy, camera.cx, camera.cy)
    inl = np.arange(len(points))
    x = np.zeros(6)
    nfev = 0
    for _ in range(rounds):
        if len(inl) < 3:
            break
        # sigmas per residual row (u, v, u_R); the Jacobian has three rows per correspondence
        prob = _PoseProblem(pc0_all[inl], obs[inl], stereo[inl], sig[inl], K)
        sol = least_squares(prob.residuals, x, jac=prob.jacobian, loss="huber",
                            f_scale=float(np.sqrt(CHI2_STEREO)), max_nfev=max_nfev, method="trf", x_scale=1.0)
        x, nfev = sol.x, nfev + int(sol.nfev)
        pc_all = _transform(x, pc0_all)
        r = _residuals(pc_all, obs, stereo, K)
        inl = np.flatnonzero(((r ** 2).sum(axis=1) < gate) & (pc_all[:, 2] > DEPTH_MIN))
    D = np.eye(4)
    D[:3, :3], D[:3, 3] = Rotation.from_rotvec(x[:3]).as_matrix(), x[3:]
    T_new = np.linalg.inv(D @ T_cw)
    if len(inl):
        r = _residuals(_transform(x, pc0_all[inl]), obs[inl], stereo[inl], K) / sig[inl]
        n_comp = 2 * len(inl) + int(stereo[inl].sum())
        rmse = float(np.sqrt((r ** 2).sum() / n_comp))
    else:
        rmse = float("inf")
    return PoseFit(T_new, inl, rmse, nfev)
