"""The oracle detector: the true object boxes of the synthetic sequence, read from its ``objects.json``.

``objects.json`` (written by the synthetic renderer) is
``{"classes": [...], "frames": [{"timestamp": t, "rgb": "rgb/T.png", "objects": [{"class": c,
"box": [x0, y0, x1, y1]}]}]}``; frames are matched by timestamp. With it the spatially-adaptive attack can be
studied without a detector's misses and false boxes.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from advslam.detect.base import Detection, Detector, check_rgb, clip_box
from advslam.errors import DetectError
from advslam.core.provenance import sha256_file

logger = logging.getLogger(__name__)

OBJECTS_FILE = "objects.json"
#: Timestamps match when closer than this (seconds); TUM writes 6 decimals, frames are >= 30 ms apart.
TIMESTAMP_TOL = 1e-3


class ObjectsFile:
    """One parsed ``objects.json``: sorted timestamps and the detections of each frame."""

    def __init__(self, path: Path):
        self.path = path
        try:
            doc = json.loads(path.read_text())
            classes = [str(c) for c in doc["classes"]]
            frames = doc["frames"]
        except FileNotFoundError:
            raise DetectError(f"{path}: not found; the oracle detector needs the synthetic sequence's "
                              f"{OBJECTS_FILE} (render it with `advslam synth`)") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise DetectError(f"{path}: not an objects file ({type(exc).__name__}: {exc}); expected "
                              '{"classes": [...], "frames": [{"timestamp", "rgb", "objects"}]}') from None
        index = {c: i for i, c in enumerate(classes)}
        rows: list[tuple[float, list[Detection]]] = []
        for k, fr in enumerate(frames):
            try:
                ts = float(fr["timestamp"])
                dets = []
                for obj in fr.get("objects", []):
                    name = str(obj["class"])
                    if name not in index:
                        raise DetectError(f"{path}: frames[{k}] has class {name!r}, not in classes {classes}")
                    x0, y0, x1, y1 = (float(v) for v in obj["box"])
                    dets.append(Detection(index[name], name, 1.0, (x0, y0, x1, y1)))
            except (KeyError, TypeError, ValueError) as exc:
                raise DetectError(f"{path}: frames[{k}] is malformed ({type(exc).__name__}: {exc})") from None
            rows.append((ts, dets))
        rows.sort(key=lambda r: r[0])
        self.classes = classes
        self.timestamps = np.array([r[0] for r in rows])
        self.detections = [r[1] for r in rows]
        self.sha256 = sha256_file(path)

    def at(self, timestamp: float) -> list[Detection]:
        if len(self.timestamps) == 0:
            raise DetectError(f"{self.path}: no frames")
        k = int(np.argmin(np.abs(self.timestamps - timestamp)))
        if abs(self.timestamps[k] - timestamp) > TIMESTAMP_TOL:
            raise DetectError(f"{self.path}: no frame at timestamp {timestamp:.6f} (nearest "
                              f"{self.timestamps[k]:.6f}); is this the objects file of this sequence?")
        return self.detections[k]


class OracleDetector(Detector):
    """Boxes from ``objects.json``. ``path``: the file or its sequence directory; None = find it beside
    each frame's ``rgb/`` folder (so one ``oracle`` spec serves every synthetic sequence)."""

    cacheable = False

    def __init__(self, path: str | Path | None = None):
        self.conf_threshold = self.nms_threshold = 0.0
        self._files: dict[Path, ObjectsFile] = {}
        self.path = None
        if path is not None:
            p = Path(path)
            self.path = p / OBJECTS_FILE if p.is_dir() else p
            self._load(self.path)
        self.spec = "oracle" if self.path is None else f"oracle:{self.path}"

    @property
    def weights_sha256(self) -> str:  # type: ignore[override]
        return self._files[self.path].sha256 if self.path is not None else ""

    def _load(self, path: Path) -> ObjectsFile:
        path = path.resolve()
        if path not in self._files:
            self._files[path] = ObjectsFile(path)
            logger.debug("oracle: %s, %d frames", path, len(self._files[path].timestamps))
        return self._files[path]

    def _infer(self, rgb: np.ndarray) -> list[Detection]:
        raise DetectError("the oracle detector matches frames by timestamp: call detect(rgb, timestamp=...) "
                          "or detect_frame(frame)")

    def _lookup(self, path: Path, timestamp: float, shape: tuple[int, ...]) -> list[Detection]:
        h, w = shape[:2]
        out = []
        for d in self._load(path).at(timestamp):
            box = clip_box(*d.box, w, h)
            if box is not None:
                out.append(Detection(d.class_id, d.class_name, d.score, box))
        return out

    def detect(self, rgb: np.ndarray, timestamp: float | None = None) -> list[Detection]:
        rgb = check_rgb(rgb)
        if timestamp is None:
            return self._infer(rgb)
        if self.path is None:
            return self._no_path()
        return self._lookup(self.path, timestamp, rgb.shape)

    def detect_frame(self, frame) -> list[Detection]:
        path = self.path
        if path is None:
            if getattr(frame, "rgb_path", None) is None:
                return self._no_path()
            path = Path(frame.rgb_path).parent.parent / OBJECTS_FILE
        return self._lookup(path, frame.timestamp, check_rgb(frame.rgb).shape)

    def _no_path(self) -> list[Detection]:
        raise DetectError("oracle detector without a path needs frames read from a sequence directory "
                          f"(frame.rgb_path); or give oracle:SEQ_DIR / oracle:{OBJECTS_FILE}")
