"""Guided matching by projection, ORB-SLAM2's ``ORBmatcher::SearchByProjection``.

:func:`search_by_projection` projects map points into a predicted pose and matches each to the keypoints
within a search radius of its projection (descriptor distance + ratio test among those candidates, then one
landmark per keypoint). The candidates are the :data:`MAX_CANDIDATES` nearest keypoints inside the radius,
from scipy's KD-tree in one vectorised query (all of them, as ORB-SLAM2 takes, would need a ragged per-point
list; at ~1000 keypoints per frame a 15 px circle holds two or three on average), so only nearby pairs are
ever compared. For ORB's pyramid the radius and the candidates follow each map point's predicted level, as in
ORB-SLAM2. Tracking (:mod:`advslam.slam.tracking`) and fusion (:mod:`advslam.slam.local_mapping`) both use it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from advslam.data.camera import Camera
from advslam.errors import SlamError
from advslam.slam.geometry import DEPTH_MIN, project
#: Keypoints considered around each projected map point (the nearest ones within the search radius; for a
#: pyramid, this many from each of the two levels searched).
MAX_CANDIDATES = 8


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise distances of paired descriptors: Hamming bits for uint8, Euclidean for unit float vectors."""
    if a.dtype == np.uint8:
        if a.shape[1] % 8 == 0:  # the same bit count over 8-byte words: an eighth of the elements
            a = np.ascontiguousarray(a).view(np.uint64)
            b = np.ascontiguousarray(b).view(np.uint64)
        return np.bitwise_count(np.bitwise_xor(a, b)).sum(axis=1, dtype=np.int64).astype(np.float64)
    cos = np.einsum("ij,ij->i", a.astype(np.float64), b.astype(np.float64))
    return np.sqrt(np.maximum(2.0 - 2.0 * cos, 0.0))


def max_descriptor_distance(binary: bool, max_hamming: int, min_similarity: float) -> float:
    """The absolute descriptor test of :mod:`advslam.slam.matching`, as a distance."""
    return float(max_hamming) if binary else float(np.sqrt(max(2.0 - 2.0 * min_similarity, 0.0)))


class KeypointIndex:
    """A frame's keypoints indexed for :func:`search_by_projection`, built once per frame: a frame is searched
    two to four times (motion model, wider radius, local map, reference keyframe), always on the same
    keypoints. ``uv``: undistorted pixels; for a multi-scale front end, ``sigma`` (each keypoint's level
    sigma, the scale factor to the power of its level) and ``pyramid`` (scale factor, levels)."""

    def __init__(self, uv: np.ndarray, sigma: np.ndarray | None = None,
                 pyramid: tuple[float, int] | None = None) -> None:
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        self.tree = cKDTree(uv)
        self.pyramid = pyramid
        if pyramid is None:
            self.level = np.zeros(len(uv), np.int64)
        else:
            if sigma is None:
                raise SlamError("a multi-scale front end's keypoints need their sigmas (Features.sigma)")
            self.level = np.rint(np.log(np.asarray(sigma, np.float64)) / np.log(pyramid[0])).astype(np.int64)
        self._levels: dict[int, tuple[cKDTree | None, np.ndarray]] = {}

    def __len__(self) -> int:
        return self.tree.n

    def at_level(self, level: int) -> tuple[cKDTree | None, np.ndarray]:
        """``(tree, members)``: a KD-tree over the keypoints of pyramid ``level`` (None when it has none) and
        their indices; built on first use."""
        if level not in self._levels:
            members = np.flatnonzero(self.level == level)
            self._levels[level] = (cKDTree(self.tree.data[members]) if len(members) else None, members)
        return self._levels[level]


def search_by_projection(camera: Camera, T_wc: np.ndarray, points: np.ndarray, descriptors: np.ndarray,
                         keypoints: KeypointIndex, kp_descriptors: np.ndarray, radius: float, ratio: float,
                         max_distance: float, scales: np.ndarray | None = None,
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match map points to keypoints near their projection into ``T_wc``.

    For a multi-scale front end (``keypoints.pyramid`` set; ``scales``: each map point's sigma at 1 m, NaN
    where unknown) the search is ORB-SLAM2's ``SearchByProjection``: a map point at depth z is predicted at
    level ``n = ceil(log_f(scales / z))`` (``MapPoint::PredictScale``, clipped to the pyramid), searches
    ``radius`` times that level's scale factor, takes only keypoints of levels ``n - 1`` and ``n``, and
    applies the ratio test only when the two best candidates share a level. Not carried over: the viewing-angle
    radius factor and the distance-range (frustum) test. Without a pyramid, every map point searches ``radius``
    among all keypoints.

    Returns ``(i_kp, i_lm, visible)``: matched keypoint and map-point indices, and the mask of map points
    that project inside the image in front of the camera (ORB-SLAM2's "visible" count for point culling).
    """
    empty = np.zeros(0, np.int64)
    if len(points) == 0 or len(keypoints) == 0:
        return empty, empty, np.zeros(len(points), bool)
    uv, z = project(camera, T_wc, points)
    visible = (z > DEPTH_MIN) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) \
        & (uv[:, 1] < camera.height)
    vis = np.flatnonzero(visible)
    if not len(vis):
        return empty, empty, visible
    if keypoints.pyramid is None:
        lm, kp = _nearest(keypoints.tree, uv[vis], vis, radius)
    else:
        lm, kp = _candidates_by_level(keypoints, uv[vis], vis, scales[vis] / z[vis], radius)
    if not len(lm):
        return empty, empty, visible
    kp_level = keypoints.level
    dist = descriptor_distance(descriptors[lm], kp_descriptors[kp])
    # Per map point: best and second-best candidate (ties broken by keypoint index, so runs are reproducible).
    order = _order_by(lm, dist, kp)
    lm, kp, dist = lm[order], kp[order], dist[order]
    first = np.flatnonzero(np.r_[True, lm[1:] != lm[:-1]])
    nxt = np.minimum(first + 1, len(dist) - 1)
    has_second = np.r_[first[1:] - first[:-1] > 1, len(lm) - first[-1] > 1] & (kp_level[kp[nxt]] == kp_level[kp[first]])
    second = np.where(has_second, dist[nxt], np.inf)
    best = dist[first]
    keep = (best <= max_distance) & (best < ratio * second)
    lm, kp, best = lm[first[keep]], kp[first[keep]], best[keep]
    # One map point per keypoint: the closest in descriptor space.
    order = np.lexsort((lm, best, kp))
    _, uniq = np.unique(kp[order], return_index=True)
    sel = np.sort(order[uniq])
    return kp[sel], lm[sel], visible


def _order_by(lm: np.ndarray, dist: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """``np.lexsort((kp, dist, lm))``: by map point, then distance, then keypoint. Hamming distances are
    small integers, so the three keys pack into one int64 and one argsort gives the same order (the
    (map point, keypoint) pairs are distinct) at a third of lexsort's time."""
    if len(lm) and dist.max() < 2 ** 15 and np.array_equal(dist, np.floor(dist)) and kp.max() < 2 ** 24 \
            and lm.max() < 2 ** 24 and lm.min() >= 0 and kp.min() >= 0 and dist.min() >= 0:
        return np.argsort((lm << 39) | (dist.astype(np.int64) << 24) | kp, kind="stable")
    return np.lexsort((kp, dist, lm))


def _nearest(tree: cKDTree, uv: np.ndarray, rows: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """``(map point, keypoint)`` pairs: the :data:`MAX_CANDIDATES` nearest keypoints of ``tree`` within
    ``radius`` of each projection ``uv`` (map points ``rows``)."""
    k = min(MAX_CANDIDATES, tree.n)
    px, idx = tree.query(uv, k=k, distance_upper_bound=radius)
    px, idx = px.reshape(len(rows), k), idx.reshape(len(rows), k)
    ok = np.isfinite(px)
    return np.repeat(rows, k).reshape(len(rows), k)[ok], idx[ok].astype(np.int64)


def _candidates_by_level(keypoints: KeypointIndex, uv: np.ndarray, rows: np.ndarray, sigma_pred: np.ndarray,
                         radius: float):
    """ORB-SLAM2's candidates for a pyramid: a map point predicted at level n (``ceil`` of the log of its
    predicted sigma, as ``PredictScale``, clipped to the pyramid) gets the nearest keypoints of levels n - 1
    and n within ``radius x factor ** n``; one KD-tree per level, so the level window always has its
    :data:`MAX_CANDIDATES` a level. Map points of unknown scale search every level within ``radius``."""
    factor, levels = keypoints.pyramid
    x = np.log(sigma_pred) / np.log(factor)
    known = np.isfinite(x)
    # ceil less a hair: a point seen at the depth that created it keeps its own level.
    n = np.clip(np.ceil(np.where(known, x, 0.0) - 1e-6), 0, levels - 1).astype(np.int64)
    lm_parts, kp_parts = [], []
    if (~known).any():
        lm, kp = _nearest(keypoints.tree, uv[~known], rows[~known], radius)
        lm_parts.append(lm), kp_parts.append(kp)
    for level in np.unique(n[known]):
        at = known & (n == level)
        for lev in (level - 1, level):
            tree, members = keypoints.at_level(int(lev))
            if tree is None:
                continue
            lm, kp = _nearest(tree, uv[at], rows[at], radius * factor ** level)
            lm_parts.append(lm), kp_parts.append(members[kp])
    if not lm_parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(lm_parts), np.concatenate(kp_parts)
