"""Camera geometry for the tracker: undistortion, back-projection with depth, PnP-RANSAC, pose helpers, and the
3D-3D rigid fit (Kabsch, 3-point RANSAC) of loop verification.

Poses are 4x4 camera-to-world matrices (``T_wc``) throughout, like TUM groundtruth.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from advslam.data.camera import Camera

logger = logging.getLogger(__name__)

#: Depth readings outside this range (metres) are not trusted (Kinect v1's working range).
DEPTH_MIN, DEPTH_MAX = 0.1, 4.0


def undistort_points(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates -> ideal pinhole pixel coordinates (same K)."""
    if len(uv) == 0:
        return np.zeros((0, 2), np.float64)
    K = camera.K
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), K, camera.dist_coeffs, P=K)
    return out.reshape(-1, 2)


def sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth (metres, 0 = invalid) at the nearest pixel of each keypoint of the (distorted) image.

    TUM depth is registered to the distorted RGB image, so it is read at the raw keypoint position.
    """
    if len(uv) == 0:
        return np.zeros(0, np.float64)
    h, w = depth.shape
    x = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    z = depth[y, x].astype(np.float64)
    z[(z < DEPTH_MIN) | (z > DEPTH_MAX) | ~np.isfinite(z)] = 0.0
    return z


def backproject(camera: Camera, uv_undist: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Points (N, 3) in the camera frame from undistorted pixels and depth."""
    x = (uv_undist[:, 0] - camera.cx) / camera.fx * z
    y = (uv_undist[:, 1] - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=1)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def project(camera: Camera, T_wc: np.ndarray, pts_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted pixel coordinates and depths of world points seen from ``T_wc``."""
    pc = transform(np.linalg.inv(T_wc), pts_w)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * pc[:, 0] / z + camera.cx
        v = camera.fy * pc[:, 1] / z + camera.cy
    return np.stack([u, v], axis=1), z


def pose_delta(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``Ta^-1 Tb``."""
    D = np.linalg.inv(Ta) @ Tb
    cos = np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arccos(cos)))


def ransac_iterations(inlier_ratio: float, max_iters: int, confidence: float = 0.99, sample: int = 4) -> int:
    """RANSAC's adaptive iteration count for the final inlier ratio (the formula OpenCV stops at)."""
    w = min(max(inlier_ratio, 1e-9), 1.0)
    if w >= 1.0:
        return 1
    denom = math.log(max(1.0 - w ** sample, 1e-12))
    return int(min(max_iters, max(1, math.ceil(math.log(1.0 - confidence) / denom))))


@dataclass
class PnPResult:
    ok: bool
    T_wc: np.ndarray | None
    inliers: np.ndarray  #: indices into the input correspondences
    iterations: int  #: RANSAC iterations (deterministic, from the adaptive formula)


def solve_pnp(camera: Camera, pts_w: np.ndarray, uv_undist: np.ndarray, reproj_px: float = 3.0,
              max_iters: int = 200, confidence: float = 0.99, min_points: int = 6,
              seed: int = 0) -> PnPResult:
    """Camera pose from 3D world points and their undistorted pixels: P3P/EPnP RANSAC, then LM on inliers."""
    n = len(pts_w)
    if n < min_points:
        return PnPResult(False, None, np.zeros(0, np.int64), 0)
    obj = np.ascontiguousarray(pts_w, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_undist, np.float64).reshape(-1, 1, 2)
    # OpenCV's PnP RANSAC draws its samples from a generator of its own with a fixed seed (cv2.setRNGSeed does
    # not reach it), so a seed takes effect by the order of the correspondences it samples from; seed 0 keeps
    # the input order.
    order = np.random.default_rng(seed).permutation(n) if seed else np.arange(n)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj[order], img[order], camera.K, None, iterationsCount=max_iters,
                                             reprojectionError=reproj_px, confidence=confidence,
                                             flags=cv2.SOLVEPNP_AP3P)
    if not ok or inl is None or len(inl) < min_points:
        return PnPResult(False, None, np.zeros(0, np.int64), max_iters)
    inl = np.sort(order[inl.ravel().astype(np.int64)])
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], camera.K, None, rvec, tvec)
    # Re-score every correspondence against the refined pose (RANSAC's set came from a minimal sample).
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, None)
    err = np.linalg.norm(proj.reshape(-1, 2) - img.reshape(-1, 2), axis=1)
    inl = np.flatnonzero(err < reproj_px)
    if len(inl) < min_points:
        return PnPResult(False, None, inl, max_iters)
    R, _ = cv2.Rodrigues(rvec)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec.ravel()
    return PnPResult(True, np.linalg.inv(T_cw), inl, ransac_iterations(len(inl) / n, max_iters, confidence))


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid transforms (..., 4, 4) minimising ``|dst - T src|`` for batches of point sets (..., n, 3)."""
    cs, cd = src.mean(axis=-2, keepdims=True), dst.mean(axis=-2, keepdims=True)
    H = np.swapaxes(src - cs, -1, -2) @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    T = np.zeros(H.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = cd[..., 0, :] - (R @ cs[..., 0, :, None])[..., 0]
    T[..., 3, 3] = 1.0
    return T


def ransac_rigid(src: np.ndarray, dst: np.ndarray, max_dist: float, iterations: int = 300,
                 seed: int = 0) -> tuple[np.ndarray | None, np.ndarray]:
    """3-point RANSAC for ``dst ~ T src`` then refits on the inliers; (T, inlier indices) or (None, [])."""
    n = len(src)
    if n < 3:
        return None, np.zeros(0, np.int64)
    rng = np.random.default_rng(seed)
    # Distinct triples: the first 3 of a random permutation's key per hypothesis.
    samples = np.argsort(rng.random((iterations, n)), axis=1)[:, :3]
    T = kabsch(src[samples], dst[samples])  # (iters, 4, 4)
    res = np.linalg.norm(np.einsum("hij,nj->hni", T[:, :3, :3], src) + T[:, None, :3, 3] - dst, axis=2)
    count = (res < max_dist).sum(axis=1)
    best = int(np.argmax(count))  # the first of equally good hypotheses: deterministic
    inl = np.flatnonzero(res[best] < max_dist)
    if len(inl) < 3:
        return None, np.zeros(0, np.int64)
    Tb = T[best]
    for _ in range(3):  # refit on the inliers, re-score: converges in one or two rounds
        Tb = kabsch(src[inl], dst[inl])
        new = np.flatnonzero(np.linalg.norm(transform(Tb, src) - dst, axis=1) < max_dist)
        if len(new) < 3 or np.array_equal(new, inl):
            break
        inl = new
    return Tb, inl
