"""Descriptor matching: mutual nearest neighbours with Lowe's ratio test and an absolute threshold.

Float descriptors (L2-normalised) are compared by cosine similarity in one matrix product (torch, which uses
the BLAS threads); ORB's binary descriptors by Hamming distance with OpenCV's brute-force distance.

ORB-SLAM2: ``ORBmatcher``'s descriptor matching (``SearchByBoW``, ``SearchForInitialization``). Departs: all
pairs are compared (no restriction to shared vocabulary nodes), mutual nearest neighbours, and no orientation
histogram (the CNN front ends give no keypoint angle).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

logger = logging.getLogger(__name__)


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64)


def match_float(d0: np.ndarray, d1: np.ndarray, ratio: float = 0.9,
                min_similarity: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i0, i1)`` of mutual nearest neighbours of L2-normalised descriptors passing both tests."""
    import torch

    if len(d0) == 0 or len(d1) == 0:
        return _empty()
    with torch.inference_mode():
        sim = torch.from_numpy(d0) @ torch.from_numpy(d1).T
        k = min(2, sim.shape[1])
        top, arg = sim.topk(k, dim=1)
        back = sim.argmax(dim=0)
    top, arg, back = top.numpy(), arg.numpy(), back.numpy()
    i0 = np.arange(len(d0))
    keep = (back[arg[:, 0]] == i0) & (top[:, 0] >= min_similarity)
    if k == 2 and ratio < 1.0:
        # Ratio of Euclidean distances; for unit vectors |a-b|^2 = 2 - 2 cos.
        dist = np.sqrt(np.maximum(2.0 - 2.0 * top, 0.0))
        keep &= dist[:, 0] < ratio * dist[:, 1]
    return i0[keep], arg[keep, 0].astype(np.int64)


def match_binary(d0: np.ndarray, d1: np.ndarray, ratio: float = 0.9,
                 max_hamming: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbours of binary descriptors under Hamming distance, ratio-tested and made one-to-one.

    Mutuality is enforced by keeping, for each ``d1`` entry, only its closest ``d0`` query (ORB-SLAM's rule)
    instead of a second brute-force pass in the other direction, which would double the cost.
    ``cv2.batchDistance`` gives the two nearest as arrays (BFMatcher.knnMatch's DMatch objects cost a third
    more, in Python).
    """
    if len(d0) == 0 or len(d1) == 0:
        return _empty()
    dist, idx = cv2.batchDistance(d0, d1, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
    keep = dist[:, 0] <= max_hamming
    if dist.shape[1] > 1:
        keep &= dist[:, 0] < ratio * dist[:, 1]
    i0 = np.flatnonzero(keep)
    i1, d = idx[i0, 0].astype(np.int64), dist[i0, 0]
    # One query per train entry: the closest, the lower query index on ties.
    order = np.lexsort((i0, d))
    _, first = np.unique(i1[order], return_index=True)
    sel = np.sort(order[first])
    return i0[sel].astype(np.int64), i1[sel]


def match_descriptors(d0: np.ndarray, d1: np.ndarray, ratio: float = 0.9, min_similarity: float = 0.8,
                      max_hamming: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Match by the descriptor type: Hamming for uint8, cosine for float."""
    if d0.dtype == np.uint8:
        return match_binary(d0, d1, ratio=ratio, max_hamming=max_hamming)
    return match_float(d0, d1, ratio=ratio, min_similarity=min_similarity)
