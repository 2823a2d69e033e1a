"""Drawing detections on a frame, to check boxes by eye."""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from advslam.detect.base import Detection


def _color(class_id: int) -> tuple[int, int, int]:
    # A fixed colour per class (seeded), so the same class looks the same in every frame.
    rng = np.random.default_rng(class_id)
    return tuple(int(c) for c in rng.integers(64, 256, 3))


def draw_detections(rgb: np.ndarray, detections: Iterable[Detection]) -> np.ndarray:
    """A copy of ``rgb`` with each box and its ``class score`` label drawn."""
    out = np.ascontiguousarray(rgb).copy()
    for d in detections:
        x0, y0, x1, y1 = (int(round(v)) for v in d.box)
        color = _color(d.class_id)
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), color, 2)
        label = f"{d.class_name} {d.score:.2f}"
        (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        ty = max(y0, th + base)
        cv2.rectangle(out, (x0, ty - th - base), (x0 + tw, ty), color, -1)
        cv2.putText(out, label, (x0, ty - base), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return out
