"""The white-box matching loss (``feature:xfeat:match``, issue 11 item 1) on a real consecutive frame pair:
attacked with PGD at eps 0.03 (10 steps), the two frames keep far fewer *correct* XFeat matches (mutual nearest
neighbours under the SLAM's matcher whose keypoints agree with the groundtruth geometry within PnP's
reprojection threshold, i.e. what PnP can count as inliers) than under today's clean-distance loss and than
under the luma-matched noise control."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from advslam.attacks.apply import apply_perturbation
from advslam.attacks.base import to_tensor
from advslam.attacks.noise import sign_noise
from advslam.attacks.pgd import PGD
from advslam.attacks.surrogates import load_surrogate
from advslam.data.tum import TumSequence
from advslam.slam.features import make_extractor
from advslam.slam.matching import match_descriptors
from advslam.slam.config import SlamConfig

EPS, STEPS = 0.03, 10


@pytest.fixture(scope="module")
def pair(xyz_head):
    seq = TumSequence(xyz_head, max_frames=2)
    return seq.camera, [seq[0], seq[1]]


def correct_matches(camera, frames, rgbs, extractor) -> tuple[int, int]:
    """(all, correct) matches between two images of ``frames``' views; correct: frame 0's keypoint, lifted
    with its groundtruth depth and moved by the groundtruth relative pose, projects within the SLAM's
    reprojection threshold of its match in frame 1."""
    cfg = SlamConfig()
    f0, f1 = extractor(rgbs[0]), extractor(rgbs[1])
    i0, i1 = match_descriptors(f0.descriptors, f1.descriptors, ratio=cfg.ratio, min_similarity=cfg.min_similarity)
    p, q = f0.keypoints[i0], f1.keypoints[i1]
    z = frames[0].depth[np.clip(p[:, 1].round().astype(int), 0, camera.height - 1),
                        np.clip(p[:, 0].round().astype(int), 0, camera.width - 1)]
    ok = z > 0
    X0 = np.linalg.inv(camera.K) @ np.vstack([p.T, np.ones(len(p))]) * z
    T = np.linalg.inv(frames[1].pose) @ frames[0].pose
    X1 = T[:3, :3] @ X0 + T[:3, 3:]
    uv = (camera.K @ X1)[:2] / np.where(X1[2] > 0, X1[2], np.nan)
    err = np.linalg.norm(uv.T - q, axis=1)
    return len(p), int((ok & (err < cfg.reproj_px)).sum())


def attacked(spec: str, rgb: np.ndarray) -> np.ndarray:
    sur = load_surrogate(spec)
    delta = PGD(sur, EPS, steps=STEPS).perturbation(to_tensor(rgb))[0].permute(1, 2, 0).numpy()
    return apply_perturbation(rgb, delta)


def test_match_loss_breaks_correct_matches_on_a_real_pair(pair):
    torch.manual_seed(0)
    camera, frames = pair
    extractor = make_extractor("xfeat")
    clean = [f.rgb for f in frames]
    noise = [apply_perturbation(r, sign_noise(*r.shape[:2], EPS, seed=i, channels="shared"))
             for i, r in enumerate(clean)]
    counts = {"clean": correct_matches(camera, frames, clean, extractor),
              "noise": correct_matches(camera, frames, noise, extractor)}
    for spec in ("feature:xfeat", "feature:xfeat:match"):
        counts[spec] = correct_matches(camera, frames, [attacked(spec, r) for r in clean], extractor)
    print(counts)
    # The groundtruth check itself: most clean matches are correct.
    assert counts["clean"][1] > 0.5 * counts["clean"][0]
    new, old, control = counts["feature:xfeat:match"][1], counts["feature:xfeat"][1], counts["noise"][1]
    # "far more": the matching loss leaves well under half of what either the old loss or noise leaves.
    assert new < 0.35 * control, counts
    assert new < 0.6 * old, counts
