"""``load_detector(spec)``: a detector from a one-string spec, as the CLI and run configs give it.

Specs: ``darknet:CFG:WEIGHTS`` (YOLOv4, Yolo-Fastest), ``onnx:PATH`` (FastestDet), ``oracle`` or
``oracle:PATH`` (the synthetic sequence's true boxes). Class names come from ``coco.names`` beside the
weights.
"""

from __future__ import annotations

from advslam.detect.base import Detector
from advslam.errors import DetectError

KINDS = ("darknet", "onnx", "oracle")
_USAGE = "darknet:CFG:WEIGHTS, onnx:PATH, oracle or oracle:PATH"


def load_detector(spec: str, *, conf_threshold: float | None = None,
                  nms_threshold: float | None = None) -> Detector:
    """The detector a spec names; thresholds default to each model's own (see ``advslam.detect.opencv_dnn``)."""
    if not isinstance(spec, str) or not spec.strip():
        raise DetectError(f"detector spec {spec!r} is empty; give one of {_USAGE}")
    kind, _, rest = spec.strip().partition(":")
    for name, v in (("conf_threshold", conf_threshold), ("nms_threshold", nms_threshold)):
        if v is not None and not 0.0 <= v <= 1.0:
            raise DetectError(f"{name}={v} is outside [0, 1]")
    thresholds = {k: v for k, v in (("conf_threshold", conf_threshold), ("nms_threshold", nms_threshold))
                  if v is not None}
    if kind == "darknet":
        parts = rest.split(":")
        if len(parts) != 2 or not all(parts):
            raise DetectError(f"malformed detector spec {spec!r}: darknet needs darknet:CFG:WEIGHTS "
                              "(two paths separated by ':')")
        from advslam.detect.opencv_dnn import DarknetYolo

        return DarknetYolo(parts[0], parts[1], **thresholds)
    if kind == "onnx":
        if not rest:
            raise DetectError(f"malformed detector spec {spec!r}: onnx needs onnx:PATH")
        from advslam.detect.opencv_dnn import FastestDet

        return FastestDet(rest, **thresholds)
    if kind == "oracle":
        if thresholds:
            raise DetectError("the oracle detector has no thresholds (its boxes are the true ones)")
        from advslam.detect.oracle import OracleDetector

        return OracleDetector(rest or None)
    raise DetectError(f"unknown detector kind {kind!r} in spec {spec!r}; give one of {_USAGE}")
