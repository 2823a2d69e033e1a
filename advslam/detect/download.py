"""Fetching the study's detector, YOLOv4 (AlexeyAB darknet release), for ``advslam download-model``."""

from __future__ import annotations

import logging
from pathlib import Path

from advslam.data.download import fetch
from advslam.errors import DetectError, DownloadError
from advslam.core.paths import shared_dir

logger = logging.getLogger(__name__)

YOLOV4_CFG_URL = "https://raw.githubusercontent.com/AlexeyAB/darknet/master/cfg/yolov4.cfg"
YOLOV4_WEIGHTS_URL = ("https://github.com/AlexeyAB/darknet/releases/download/darknet_yolo_v3_optimal/"
                      "yolov4.weights")
COCO_NAMES_URL = "https://raw.githubusercontent.com/AlexeyAB/darknet/master/data/coco.names"
#: Size of the released yolov4.weights (245.8 MB). No published sha256 is known to us, so the download is
#: checked by size and by OpenCV loading it together with the cfg.
YOLOV4_WEIGHTS_BYTES = 257_717_640
MODELS = ("yolov4",)


def offline_alternative() -> str:
    """The ``--detector`` spec of the Yolo-Fastest that ships with the shared offline assets."""
    root = shared_dir()
    d = (root / "models" / "detect") if root else Path("$ADVSLAM_SHARED/models/detect")
    return f"darknet:{d}/yolo-fastest-1.1-xl.cfg:{d}/yolo-fastest-1.1-xl.weights"


def download_model(name: str, to: str | Path) -> str:
    """Fetch a detector into ``to`` and return its ``--detector`` spec."""
    if name not in MODELS:
        raise DownloadError(f"unknown model {name!r}; known: {', '.join(MODELS)}")
    to = Path(to)
    cfg, weights, names = to / "yolov4.cfg", to / "yolov4.weights", to / "coco.names"
    try:
        # Small files first, so that an offline machine fails in seconds, not after the weights.
        fetch(YOLOV4_CFG_URL, cfg)
        fetch(COCO_NAMES_URL, names)
        fetch(YOLOV4_WEIGHTS_URL, weights, desc="yolov4.weights")
    except DownloadError as exc:
        raise DownloadError(f"{exc}\nOffline, use the Yolo-Fastest detector of the shared assets instead: "
                            f"--detector {offline_alternative()}") from exc
    size = weights.stat().st_size
    if size != YOLOV4_WEIGHTS_BYTES:
        bad = weights.with_name(weights.name + ".corrupt")
        weights.replace(bad)
        raise DownloadError(f"{YOLOV4_WEIGHTS_URL}: got {size} bytes, expected {YOLOV4_WEIGHTS_BYTES}; moved "
                            f"to {bad}, run again")
    spec = f"darknet:{cfg}:{weights}"
    from advslam.detect.loader import load_detector

    try:
        load_detector(spec)
    except DetectError as exc:
        raise DownloadError(f"downloaded YOLOv4 does not load: {exc}") from exc
    logger.info("YOLOv4 ready: %s", spec)
    return spec
