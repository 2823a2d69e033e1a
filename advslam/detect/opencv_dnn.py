"""COCO detectors run with OpenCV DNN: darknet YOLO (the study's YOLOv4; offline Yolo-Fastest) and the
FastestDet ONNX model.

Both models output boxes normalized to the network input; they are mapped back to frame pixels with the
same ``cv2.dnn.Image2BlobParams`` that made the input blob, so letterboxing and resizing cannot disagree.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np

from advslam.detect.base import Detection, Detector, clip_box
from advslam.errors import DetectError
from advslam.core.provenance import sha256_file

logger = logging.getLogger(__name__)

#: Darknet's ``detector test`` default confidence (objectness x class probability) and NMS IoU.
YOLO_CONF = 0.25
YOLO_NMS = 0.45
#: FastestDet's own demo (runtime.py): score = obj^0.6 * cls^0.4 > 0.65, class-agnostic NMS at IoU 0.45.
FASTESTDET_CONF = 0.65
FASTESTDET_NMS = 0.45
FASTESTDET_SIZE = (352, 352)


def _need_file(path: Path, what: str, hint: str) -> Path:
    if not path.is_file():
        raise DetectError(f"{what} {path} not found; {hint}")
    return path


def read_names(path: Path, n_classes: int | None = None) -> list[str]:
    """Class names, one per line (darknet's ``coco.names``)."""
    _need_file(path, "class names file", "put coco.names beside the weights (`advslam download-model yolov4` "
               "fetches it)")
    names = [ln.strip() for ln in path.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
    if n_classes is not None and len(names) != n_classes:
        raise DetectError(f"{path}: {len(names)} class names, but the model predicts {n_classes} classes")
    return names


def _blob_params(size: tuple[int, int], swap_rb: bool, letterbox: bool) -> cv2.dnn.Image2BlobParams:
    p = cv2.dnn.Image2BlobParams()
    p.scalefactor = (1 / 255.0,) * 4
    p.size = size
    p.swapRB = swap_rb
    p.paddingmode = cv2.dnn.DNN_PMODE_LETTERBOX if letterbox else cv2.dnn.DNN_PMODE_NULL
    return p


def _to_frame(params: cv2.dnn.Image2BlobParams, boxes_norm: np.ndarray, width: int, height: int
              ) -> np.ndarray:
    """``(N, 4)`` normalized ``cx, cy, w, h`` on the network input -> ``(N, 4)`` ``x, y, w, h`` frame pixels."""
    bw, bh = params.size
    rects = np.column_stack([(boxes_norm[:, 0] - boxes_norm[:, 2] / 2) * bw,
                             (boxes_norm[:, 1] - boxes_norm[:, 3] / 2) * bh,
                             boxes_norm[:, 2] * bw, boxes_norm[:, 3] * bh])
    # Integer blob rects: OpenCV's mapping takes cv::Rect; rounding costs < 1 network pixel.
    out = params.blobRectsToImageRects(np.round(rects).astype(np.int32).tolist(), (width, height))
    return np.asarray(out, dtype=np.float64).reshape(-1, 4)


def _nms(rects: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, conf: float, iou: float,
         per_class: bool) -> np.ndarray:
    if len(rects) == 0:
        return np.zeros(0, dtype=int)
    r = rects.tolist()
    s = scores.astype(float).tolist()
    if per_class:
        keep = cv2.dnn.NMSBoxesBatched(r, s, class_ids.astype(int).tolist(), conf, iou)
    else:
        keep = cv2.dnn.NMSBoxes(r, s, conf, iou)
    return np.asarray(keep, dtype=int).reshape(-1)


def _detections(rects: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, keep: np.ndarray,
                names: list[str], width: int, height: int) -> list[Detection]:
    out = []
    for k in keep[np.argsort(-scores[keep], kind="stable")]:
        x, y, w, h = rects[k]
        box = clip_box(x, y, x + w, y + h, width, height)
        if box is not None:
            cid = int(class_ids[k])
            out.append(Detection(cid, names[cid], float(scores[k]), box))
    return out


def _cfg_net_section(cfg: Path) -> dict[str, str]:
    """``key=value`` pairs of a darknet cfg's ``[net]`` section (input size, ``letter_box``)."""
    section, out = None, {}
    for line in cfg.read_text(errors="replace").splitlines():
        line = line.split("#", 1)[0].strip()
        if line.startswith("["):
            if section in ("net", "network"):
                break
            section = line.strip("[]").strip()
        elif section in ("net", "network") and "=" in line:
            k, v = (t.strip() for t in line.split("=", 1))
            out[k] = v
    return out


class DarknetYolo(Detector):
    """A darknet YOLO (v3/v4, Yolo-Fastest) through ``cv2.dnn.readNetFromDarknet``.

    Input: RGB scaled to [0, 1] (darknet's convention), plainly resized to the cfg's width x height unless
    the cfg sets ``letter_box=1``: AlexeyAB's darknet, which trained YOLOv4 and Yolo-Fastest, resizes without
    keeping the aspect ratio by default, and that is also how OpenCV's DNN samples run YOLO. Scores are
    OpenCV's region-layer outputs, objectness x class probability, as darknet's ``-thresh``.
    """

    def __init__(self, cfg: str | Path, weights: str | Path, conf_threshold: float = YOLO_CONF,
                 nms_threshold: float = YOLO_NMS, names: str | Path | None = None):
        self.cfg = _need_file(Path(cfg), "darknet cfg", "give darknet:CFG:WEIGHTS with existing files")
        self.weights = _need_file(Path(weights), "darknet weights",
                                  "give darknet:CFG:WEIGHTS with existing files (`advslam download-model "
                                  "yolov4 --to DIR` fetches YOLOv4)")
        self.spec = f"darknet:{self.cfg}:{self.weights}"
        self.conf_threshold, self.nms_threshold = float(conf_threshold), float(nms_threshold)
        net_cfg = _cfg_net_section(self.cfg)
        try:
            self.size = (int(net_cfg.get("width", 416)), int(net_cfg.get("height", 416)))
        except ValueError:
            raise DetectError(f"{self.cfg}: [net] width/height {net_cfg.get('width')!r}x"
                              f"{net_cfg.get('height')!r} are not integers") from None
        self.letterbox = net_cfg.get("letter_box", "0").strip() == "1"
        try:
            self.net = cv2.dnn.readNetFromDarknet(str(self.cfg), str(self.weights))
        except cv2.error as exc:
            raise DetectError(f"OpenCV cannot read darknet model {self.cfg} + {self.weights}: "
                              f"{str(exc).strip().splitlines()[-1]}; is the weights file complete and "
                              "made for this cfg?") from exc
        self._check_complete()
        self.out_names = self.net.getUnconnectedOutLayersNames()
        classes = {int(m) for m in re.findall(r"^\s*classes\s*=\s*(\d+)", self.cfg.read_text(), re.M)}
        if len(classes) != 1:
            raise DetectError(f"{self.cfg}: expected one 'classes=' value over its [yolo] layers, got {classes}")
        self.names = read_names(Path(names) if names else self.weights.parent / "coco.names", classes.pop())
        self.weights_sha256 = sha256_file(self.weights)
        self.params_blob = _blob_params(self.size, swap_rb=False, letterbox=self.letterbox)
        logger.info("darknet %s: %dx%d input, %s, %d classes", self.cfg.name, *self.size,
                    "letterbox" if self.letterbox else "plain resize", len(self.names))

    def _check_complete(self) -> None:
        # OpenCV's darknet reader silently zero-fills the parameters of a truncated weights file; compare the
        # file with the float32 parameters the cfg needs (OpenCV also counts a few non-weight blobs such as
        # the [yolo] anchors, hence a margin rather than equality).
        n_params = sum(int(b.size) for i in range(1, len(self.net.getLayerNames()) + 1)
                       for b in self.net.getLayer(i).blobs)
        size = self.weights.stat().st_size
        if size < 0.99 * 4 * n_params:
            raise DetectError(f"{self.weights}: {size} bytes, but {self.cfg.name} needs about {4 * n_params} "
                              "bytes of weights; truncated download or weights of another cfg")

    def _infer(self, rgb: np.ndarray) -> list[Detection]:
        h, w = rgb.shape[:2]
        self.net.setInput(cv2.dnn.blobFromImageWithParams(rgb, self.params_blob))
        rows = np.concatenate([o.reshape(-1, o.shape[-1]) for o in self.net.forward(self.out_names)])
        cls = rows[:, 5:]
        class_ids = cls.argmax(1)
        scores = cls[np.arange(len(rows)), class_ids]
        sel = scores >= self.conf_threshold
        rows, class_ids, scores = rows[sel], class_ids[sel], scores[sel]
        rects = _to_frame(self.params_blob, rows[:, :4], w, h)
        keep = _nms(rects, scores, class_ids, self.conf_threshold, self.nms_threshold, per_class=True)
        return _detections(rects, scores, class_ids, keep, self.names, w, h)


class FastestDet(Detector):
    """FastestDet (dog-qiuqiu) ONNX through ``cv2.dnn.readNetFromONNX``.

    The repo's conventions, checked on fr1_xyz frames: BGR input (the repo feeds ``cv2.imread`` images)
    resized with INTER_AREA to 352x352 (no letterbox), scaled to [0, 1]; one ``(1, 5 + C, 22, 22)`` output
    whose channels per cell are objectness (already sigmoid), 4 box values, C class probabilities (already
    softmax). A cell's box centre is ``(col + tanh(t0), row + tanh(t1)) / 22``, its size
    ``sigmoid(t2), sigmoid(t3)`` of the image, its score ``obj^0.6 * cls^0.4``; NMS is class-agnostic.
    """

    def __init__(self, path: str | Path, conf_threshold: float = FASTESTDET_CONF,
                 nms_threshold: float = FASTESTDET_NMS, names: str | Path | None = None,
                 size: tuple[int, int] = FASTESTDET_SIZE):
        self.path = _need_file(Path(path), "ONNX model", "give onnx:PATH with an existing file")
        self.spec = f"onnx:{self.path}"
        self.conf_threshold, self.nms_threshold = float(conf_threshold), float(nms_threshold)
        self.size = tuple(size)
        try:
            self.net = cv2.dnn.readNetFromONNX(str(self.path))
        except cv2.error as exc:
            raise DetectError(f"OpenCV cannot read ONNX model {self.path}: "
                              f"{str(exc).strip().splitlines()[-1]}") from exc
        self.params_blob = _blob_params(self.size, swap_rb=True, letterbox=False)
        probe = self._forward(np.zeros((self.size[1], self.size[0], 3), np.uint8))
        if probe.ndim != 3 or probe.shape[0] <= 5:
            raise DetectError(f"{self.path}: output of shape {probe.shape} is not FastestDet's "
                              "(5 + classes) x H x W map; only FastestDet ONNX models are supported")
        self.names = read_names(Path(names) if names else self.path.parent / "coco.names", probe.shape[0] - 5)
        self.weights_sha256 = sha256_file(self.path)

    def _forward(self, rgb: np.ndarray) -> np.ndarray:
        small = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        self.net.setInput(cv2.dnn.blobFromImageWithParams(small, self.params_blob))
        return self.net.forward()[0]

    def _infer(self, rgb: np.ndarray) -> list[Detection]:
        h, w = rgb.shape[:2]
        fmap = self._forward(rgb)
        _, gh, gw = fmap.shape
        cls = fmap[5:].reshape(fmap.shape[0] - 5, -1)
        class_ids = cls.argmax(0)
        scores = fmap[0].reshape(-1) ** 0.6 * cls[class_ids, np.arange(cls.shape[1])] ** 0.4
        sel = np.flatnonzero(scores > self.conf_threshold)
        rows, cols = np.divmod(sel, gw)
        t = fmap[1:5].reshape(4, -1)[:, sel]
        boxes_norm = np.column_stack([(cols + np.tanh(t[0])) / gw, (rows + np.tanh(t[1])) / gh,
                                      1 / (1 + np.exp(-t[2])), 1 / (1 + np.exp(-t[3]))])
        # The output is normalized to the image itself (plain resize), so no blob mapping is needed.
        rects = np.column_stack([(boxes_norm[:, 0] - boxes_norm[:, 2] / 2) * w,
                                 (boxes_norm[:, 1] - boxes_norm[:, 3] / 2) * h,
                                 boxes_norm[:, 2] * w, boxes_norm[:, 3] * h])
        keep = _nms(rects, scores[sel], class_ids[sel], self.conf_threshold, self.nms_threshold,
                    per_class=False)
        return _detections(rects, scores[sel], class_ids[sel], keep, self.names, w, h)
