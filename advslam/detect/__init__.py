"""Object detectors for the spatially-adaptive attack.

``load_detector(spec)`` gives a :class:`Detector` whose ``detect(rgb)`` returns :class:`Detection` boxes in
frame pixels; ``detection_stats`` and ``boxes_mask`` give the study's Table 3 and the attack mask. Names are
imported lazily so that ``advslam --help`` does not load OpenCV.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Detection": "advslam.detect.base",
    "Detector": "advslam.detect.base",
    "load_detector": "advslam.detect.loader",
    "boxes_mask": "advslam.detect.stats",
    "detection_stats": "advslam.detect.stats",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
