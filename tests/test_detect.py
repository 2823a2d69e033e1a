"""Object detectors: box geometry, Table 3 statistics, the oracle, the real COCO detectors on fr1_xyz."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from advslam.attacks.schedules import make_schedule
from advslam.detect import Detection, boxes_mask, detection_stats, load_detector
from advslam.errors import DetectError, DownloadError

MODELS = "models/detect"


def _det(box, name="cup", cid=41, score=0.9):
    return Detection(cid, name, score, tuple(float(v) for v in box))


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


# --- geometry and statistics -------------------------------------------------------------------------

def test_boxes_mask_covers_exactly_the_box_pixels():
    m = boxes_mask([_det((2, 3, 12, 8))], (20, 30, 3))
    assert m.shape == (20, 30) and m.dtype == bool and m.sum() == 50
    assert m[3:8, 2:12].all()
    # fractional edges: pixel centres decide; outside parts are clipped
    m = boxes_mask([_det((-5.0, 0.4, 1.6, 2.5))], (4, 4))
    np.testing.assert_array_equal(np.argwhere(m), [[0, 0], [0, 1], [1, 0], [1, 1]])
    assert not boxes_mask([], (4, 4)).any()
    with pytest.raises(DetectError, match="shape"):
        boxes_mask([], (4,))


def test_detection_stats_uses_the_union_of_boxes():
    frames = [
        [_det((0, 0, 10, 10)), _det((5, 0, 15, 10), "tv", 62)],  # union 150 of 400 px (not 200)
        [],
        [_det((0, 0, 20, 20))],  # whole image
        [_det((0, 0, 10, 20), "tv", 62)],  # half
    ]
    s = detection_stats(frames, (20, 20))
    assert s["frames"] == 4
    assert s["frames_with_detection_pct"] == pytest.approx(75.0)
    assert s["mean_box_area_pct"] == pytest.approx((37.5 + 0 + 100 + 50) / 4)
    assert s["mean_box_area_pct_detected"] == pytest.approx((37.5 + 100 + 50) / 3)
    assert s["classes"] == {"tv": 2, "cup": 2}
    with pytest.raises(DetectError, match="no frames"):
        detection_stats([], (20, 20))


def test_detection_json_round_trip():
    d = _det((1.5, 2, 3, 4.25))
    assert Detection.from_dict(json.loads(json.dumps(d.to_dict()))) == d


# --- bad specs and files -----------------------------------------------------------------------------

@pytest.mark.parametrize("spec, match", [
    ("", "empty"),
    ("yolo:x.cfg", "unknown detector kind 'yolo'"),
    ("darknet:only.cfg", "darknet:CFG:WEIGHTS"),
    ("darknet:a.cfg:b.weights:c", "darknet:CFG:WEIGHTS"),
    ("onnx:", "onnx:PATH"),
    ("darknet:/nonexistent/y.cfg:/nonexistent/y.weights", "darknet cfg /nonexistent/y.cfg not found"),
    ("onnx:/nonexistent/m.onnx", "ONNX model /nonexistent/m.onnx not found"),
    ("oracle:/nonexistent/objects.json", "objects.json: not found"),
])
def test_bad_specs_raise_detect_error(spec, match):
    with pytest.raises(DetectError, match=match):
        load_detector(spec)


def test_bad_model_files(shared, tmp_path):
    cfg = shared(f"{MODELS}/yolo-fastest-1.1-xl.cfg")
    weights = shared(f"{MODELS}/yolo-fastest-1.1-xl.weights")
    with pytest.raises(DetectError, match="darknet weights .*missing.weights not found"):
        load_detector(f"darknet:{cfg}:{tmp_path / 'missing.weights'}")
    # weights without coco.names beside them
    w = tmp_path / "y.weights"
    shutil.copy(weights, w)
    with pytest.raises(DetectError, match="coco.names"):
        load_detector(f"darknet:{cfg}:{w}")
    # a truncated download
    shutil.copy(shared(f"{MODELS}/coco.names"), tmp_path / "coco.names")
    w.write_bytes(weights.read_bytes()[:500_000])
    with pytest.raises(DetectError, match="truncated"):
        load_detector(f"darknet:{cfg}:{w}")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DetectError, match="OpenCV cannot read ONNX model"):
        load_detector(f"onnx:{bad}")
    with pytest.raises(DetectError, match="outside"):
        load_detector(f"darknet:{cfg}:{weights}", conf_threshold=1.5)


def test_download_offline_names_the_shared_alternative(monkeypatch, tmp_path):
    import advslam.detect.download as dl

    def offline(url, dest, sha256=None, desc=None):
        raise DownloadError(f"{url}: cannot connect (no network)")

    monkeypatch.setattr(dl, "fetch", offline)
    with pytest.raises(DownloadError, match="yolo-fastest-1.1-xl.cfg") as exc:
        dl.download_model("yolov4", tmp_path)
    assert "yolov4.cfg" in str(exc.value)
    with pytest.raises(DownloadError, match="unknown model"):
        dl.download_model("yolov9", tmp_path)


# --- oracle --------------------------------------------------------------------------------------------

def _objects_seq(root: Path) -> Path:
    (root / "rgb").mkdir(parents=True)
    doc = {"classes": ["cup", "book"], "frames": [
        {"timestamp": 1.0, "rgb": "rgb/1.000000.png", "objects": [{"class": "book", "box": [10, 20, 30, 40]}]},
        {"timestamp": 1.033333, "rgb": "rgb/1.033333.png",
         "objects": [{"class": "cup", "box": [50, 5, 90, 25]}, {"class": "book", "box": [-4, 0, 8, 8]}]},
        {"timestamp": 1.066667, "rgb": "rgb/1.066667.png", "objects": []},
    ]}
    (root / "objects.json").write_text(json.dumps(doc))
    return root


def test_oracle_matches_frames_by_timestamp(tmp_path):
    root = _objects_seq(tmp_path / "seq")
    rgb = np.zeros((48, 64, 3), np.uint8)
    det = load_detector(f"oracle:{root}")
    assert det.detect(rgb, timestamp=1.0) == [Detection(1, "book", 1.0, (10.0, 20.0, 30.0, 40.0))]
    # boxes are clipped to the image; the nearest timestamp within 1 ms matches
    assert [d.box for d in det.detect(rgb, timestamp=1.0333334)] == [(50.0, 5.0, 64.0, 25.0),
                                                                     (0.0, 0.0, 8.0, 8.0)]
    assert det.detect(rgb, timestamp=1.066667) == []
    with pytest.raises(DetectError, match="no frame at timestamp 2.000000"):
        det.detect(rgb, timestamp=2.0)
    with pytest.raises(DetectError, match="timestamp"):
        det.detect(rgb)
    # a bare 'oracle' finds objects.json beside each frame's rgb/ folder
    frame = SimpleNamespace(index=0, timestamp=1.0, rgb=rgb, rgb_path=root / "rgb" / "1.000000.png")
    assert load_detector("oracle").detect_frame(frame)[0].class_name == "book"
    sched = make_schedule("spatial", detector="oracle")
    d = sched.decide(0, frame)
    assert d.attack and d.mask.sum() == 20 * 20 and d.mask[20:40, 10:30].all()


def test_oracle_rejects_malformed_files(tmp_path):
    p = tmp_path / "objects.json"
    p.write_text('{"classes": ["cup"], "frames": [{"timestamp": 1.0, "objects": [{"class": "dog", '
                 '"box": [0, 0, 1, 1]}]}]}')
    with pytest.raises(DetectError, match="class 'dog'"):
        load_detector(f"oracle:{p}")
    p.write_text('{"frames": []}')
    with pytest.raises(DetectError, match="not an objects file"):
        load_detector(f"oracle:{p}")
    p.write_text('{"classes": [], "frames": [{"timestamp": 1.0, "objects": [{"class": "x"}]}]}')
    with pytest.raises(DetectError, match="frames\\[0\\]"):
        load_detector(f"oracle:{p}")


# --- the real detectors on fr1_xyz -------------------------------------------------------------------

@pytest.fixture(scope="module")
def xyz_subset(xyz_head):
    from advslam.data.tum import TumSequence

    seq = TumSequence(xyz_head)
    return [seq[i] for i in range(0, len(seq), 25)]  # 6 frames spread over the 5 s


@pytest.fixture(scope="module")
def yolo_fastest(shared):
    return load_detector(f"darknet:{shared(MODELS + '/yolo-fastest-1.1-xl.cfg')}:"
                         f"{shared(MODELS + '/yolo-fastest-1.1-xl.weights')}")


@pytest.fixture(scope="module")
def fastestdet(shared):
    return load_detector(f"onnx:{shared(MODELS + '/FastestDet.onnx')}")


def _check_boxes(dets, shape):
    h, w = shape[:2]
    for d in dets:
        x0, y0, x1, y1 = d.box
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h and 0 < d.score <= 1


def test_yolo_fastest_finds_the_desk_objects(xyz_subset, yolo_fastest):
    per_frame = [yolo_fastest.detect_frame(f) for f in xyz_subset]
    for dets, f in zip(per_frame, xyz_subset):
        _check_boxes(dets, f.rgb.shape)
        assert all(d.score >= yolo_fastest.conf_threshold for d in dets)
    stats = detection_stats(per_frame, (640, 480))
    assert stats["frames_with_detection_pct"] >= 80.0
    assert {"keyboard", "tvmonitor"} <= set(stats["classes"])
    assert 5.0 < stats["mean_box_area_pct"] < 90.0
    # the keyboard fills the lower right of frame 0
    kb = max((d for d in per_frame[0] if d.class_name == "keyboard"), key=lambda d: d.score)
    cx, cy = (kb.box[0] + kb.box[2]) / 2, (kb.box[1] + kb.box[3]) / 2
    assert cx > 320 and cy > 300


def test_fastestdet_decoding_agrees_with_yolo_fastest(xyz_subset, yolo_fastest, fastestdet):
    """Two independently trained detectors with different output layouts find the same keyboard box:
    a wrong FastestDet decoding (cell offsets, channel order, colour order) would not."""
    for f in xyz_subset[:3]:
        fd = fastestdet.detect_frame(f)
        _check_boxes(fd, f.rgb.shape)
        yk = [d.box for d in yolo_fastest.detect_frame(f) if d.class_name == "keyboard"]
        fk = [d.box for d in fd if d.class_name == "keyboard"]
        assert yk and fk
        assert max(_iou(a, b) for a in yk for b in fk) > 0.6


def test_detections_are_cached_by_content_and_parameters(xyz_subset, shared):
    cfg, w = shared(MODELS + "/yolo-fastest-1.1-xl.cfg"), shared(MODELS + "/yolo-fastest-1.1-xl.weights")
    det = load_detector(f"darknet:{cfg}:{w}")
    rgb = xyz_subset[1].rgb
    path = det.cache_path(rgb)
    first = det.detect(rgb)
    assert path.is_file() and json.loads(path.read_text())["params"]["weights_sha256"] == det.weights_sha256
    det._infer = lambda rgb: pytest.fail("cached frame was recomputed")  # type: ignore[method-assign]
    assert det.detect(rgb) == first
    strict = load_detector(f"darknet:{cfg}:{w}", conf_threshold=0.9)
    assert strict.cache_path(rgb) != path
    assert det.cache_path(rgb[::-1].copy()) != path
    assert all(d.score >= 0.9 for d in strict.detect(rgb)) and len(strict.detect(rgb)) < len(first)


def test_detect_cli_writes_table3(xyz_head, shared, tmp_path, capsys):
    from advslam.cli import main

    spec = f"onnx:{shared(MODELS + '/FastestDet.onnx')}"
    out, png = tmp_path / "stats.json", tmp_path / "boxes.png"
    assert main(["detect", str(xyz_head), "--detector", spec, "--max-frames", "3", "--out", str(out),
                 "--draw", str(png), "--draw-frame", "1"]) == 0
    printed = capsys.readouterr().out
    assert "frames with >= 1 detection" in printed and "keyboard" in printed
    doc = json.loads(out.read_text())
    assert doc["stats"]["frames"] == 3 and len(doc["per_frame"]) == 3
    assert doc["provenance"]["params"]["spec"] == spec
    assert png.stat().st_size > 10_000
    assert main(["detect", str(xyz_head), "--detector", "bogus"]) == 2
