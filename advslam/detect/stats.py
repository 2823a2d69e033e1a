"""The study's Table 3 statistics of a detector on a sequence, and the attack mask of a frame's boxes."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence

import numpy as np

from advslam.detect.base import Detection
from advslam.errors import DetectError


def boxes_mask(detections: Iterable[Detection], shape: tuple[int, ...]) -> np.ndarray:
    """HxW bool mask of the union of the boxes (``shape`` is an image's shape; extra dims are ignored).

    A pixel (column u, row v) covers ``[u, u+1) x [v, v+1)``; it is inside when its centre is inside the box,
    so a box ``(0, 0, 10, 5)`` covers exactly 10x5 pixels.
    """
    if len(shape) < 2 or shape[0] <= 0 or shape[1] <= 0:
        raise DetectError(f"boxes_mask needs an image shape (H, W[, C]), got {shape}")
    h, w = int(shape[0]), int(shape[1])
    mask = np.zeros((h, w), dtype=bool)
    for d in detections:
        x0, y0, x1, y1 = d.box
        # pixel centres u + 0.5 inside [x0, x1)  <=>  u in [ceil(x0 - 0.5), ceil(x1 - 0.5))
        c0, c1 = (int(np.clip(np.ceil(v - 0.5), 0, w)) for v in (x0, x1))
        r0, r1 = (int(np.clip(np.ceil(v - 0.5), 0, h)) for v in (y0, y1))
        mask[r0:r1, c0:c1] = True
    return mask


def detection_stats(detections_per_frame: Sequence[Sequence[Detection]],
                    image_size: tuple[int, int]) -> dict:
    """Table 3 of the study for one sequence.

    ``image_size`` is ``(width, height)`` (OpenCV's order, as :class:`advslam.data.camera.Camera`).
    Returns ``frames``, ``frames_with_detection_pct`` (% of frames with at least one box),
    ``mean_box_area_pct`` (mean over all frames of the % of pixels inside the union of that frame's boxes,
    0 for frames without boxes), ``mean_box_area_pct_detected`` (the same over frames with boxes only),
    ``mean_detections`` per frame and ``classes`` (detections per class name, most frequent first).
    """
    n = len(detections_per_frame)
    if n == 0:
        raise DetectError("detection_stats: no frames given")
    width, height = image_size
    areas = np.array([boxes_mask(dets, (height, width)).mean() * 100.0 for dets in detections_per_frame])
    hit = np.array([len(dets) > 0 for dets in detections_per_frame])
    classes = Counter(d.class_name for dets in detections_per_frame for d in dets)
    return {
        "frames": n,
        "frames_with_detection_pct": float(hit.mean() * 100.0),
        "mean_box_area_pct": float(areas.mean()),
        "mean_box_area_pct_detected": float(areas[hit].mean()) if hit.any() else 0.0,
        "mean_detections": float(np.mean([len(d) for d in detections_per_frame])),
        "classes": dict(classes.most_common()),
    }
