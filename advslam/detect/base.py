"""The detector interface: :class:`Detection`, :class:`Detector` and its per-frame result cache.

A detector maps a clean RGB frame to boxes in frame pixels. The spatially-adaptive attack only needs the
boxes, so every backend (OpenCV DNN darknet/ONNX, the synthetic sequence's oracle) returns the same
:class:`Detection` records, and CNN backends cache them per frame content so a schedule sweep over many
attack settings runs each detector once per frame.
"""

from __future__ import annotations

import hashlib
import json
import logging
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from advslam.errors import DetectError
from advslam.core.paths import cache_dir
from advslam.core.provenance import atomic_write_json, sha256_json

logger = logging.getLogger(__name__)

#: Bump when the decoding of any backend changes, so stale cached boxes are not reused.
CACHE_VERSION = 1


@dataclass(frozen=True)
class Detection:
    """One detected object; ``box`` is ``(x0, y0, x1, y1)`` in frame pixels, clipped to the image."""

    class_id: int
    class_name: str
    score: float
    box: tuple[float, float, float, float]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["box"] = list(self.box)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Detection":
        return cls(int(d["class_id"]), str(d["class_name"]), float(d["score"]),
                   tuple(float(v) for v in d["box"]))  # type: ignore[arg-type]


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` as a contiguous uint8 HxWx3 array, or a DetectError saying what it is instead."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DetectError(f"detectors take uint8 HxWx3 RGB frames, got {rgb.dtype} array of shape {rgb.shape}")
    return np.ascontiguousarray(rgb)


def clip_box(x0: float, y0: float, x1: float, y1: float, width: int, height: int
             ) -> tuple[float, float, float, float] | None:
    """The box clipped to the image, or None when nothing of it is left inside."""
    x0, x1 = float(np.clip(x0, 0, width)), float(np.clip(x1, 0, width))
    y0, y1 = float(np.clip(y0, 0, height)), float(np.clip(y1, 0, height))
    if x1 <= x0 or y1 <= y0:
        return None
    return (x0, y0, x1, y1)


class Detector(ABC):
    """Base class: ``detect(rgb)`` -> list of :class:`Detection`, cached per frame content.

    Subclasses implement :meth:`_infer` and set ``spec`` (what :func:`advslam.detect.load_detector` was
    given), ``weights_sha256`` and the thresholds; all of them enter the cache key.
    """

    spec: str
    weights_sha256: str
    conf_threshold: float
    nms_threshold: float
    #: Whether results are cached on disk (off for detectors that only read a file, like the oracle).
    cacheable: bool = True

    @abstractmethod
    def _infer(self, rgb: np.ndarray) -> list[Detection]:
        """Run the model on one uint8 RGB frame."""

    def params(self) -> dict[str, Any]:
        """What identifies this detector's output (for cache keys and run logs)."""
        return {"spec": self.spec, "weights_sha256": self.weights_sha256,
                "conf_threshold": self.conf_threshold, "nms_threshold": self.nms_threshold,
                "cache_version": CACHE_VERSION}

    def cache_path(self, rgb: np.ndarray) -> Path:
        h = hashlib.sha256()
        h.update(repr(rgb.shape).encode())
        h.update(rgb.tobytes())
        key = sha256_json({"rgb_sha256": h.hexdigest(), **self.params()})
        return cache_dir() / "detect" / key[:2] / f"{key}.json"

    def detect(self, rgb: np.ndarray, timestamp: float | None = None) -> list[Detection]:
        """Objects on one clean uint8 HxWx3 RGB frame. ``timestamp`` is only used by the oracle."""
        rgb = check_rgb(rgb)
        if not self.cacheable:
            return self._infer(rgb)
        path = self.cache_path(rgb)
        if path.is_file():
            try:
                return [Detection.from_dict(d) for d in json.loads(path.read_text())["detections"]]
            except (ValueError, KeyError, TypeError) as exc:  # a damaged cache entry is recomputed
                logger.warning("%s: unreadable cached detections (%s); recomputing", path, exc)
        dets = self._infer(rgb)
        atomic_write_json(path, {"params": self.params(), "detections": [d.to_dict() for d in dets]})
        return dets

    def detect_frame(self, frame) -> list[Detection]:
        """Objects on an :class:`advslam.data.tum.Frame` (the oracle matches it by timestamp)."""
        return self.detect(frame.rgb, timestamp=frame.timestamp)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec!r})"
