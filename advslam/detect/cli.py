"""``advslam detect`` (the study's Table 3 for a sequence) and ``advslam download-model``."""

from __future__ import annotations

import argparse

from advslam.core.cliargs import positive
from advslam.detect.loader import DETECTOR_HELP


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="run an object detector over a sequence; print Table 3 statistics")
    p.add_argument("seq_dir", help="TUM-layout sequence directory")
    p.add_argument("--detector", required=True, help=DETECTOR_HELP)
    p.add_argument("--max-frames", type=positive, default=None)
    p.add_argument("--conf", type=float, default=None, help="confidence threshold (default: the model's)")
    p.add_argument("--nms", type=float, default=None, help="NMS IoU threshold (default: the model's)")
    p.add_argument("--out", default=None, help="write the statistics and provenance as JSON here")
    p.add_argument("--draw", default=None, help="save one frame with its boxes drawn as this PNG")
    p.add_argument("--draw-frame", type=int, default=0, help="which frame --draw shows (default 0)")
    p.set_defaults(func=_detect)

    p = sub.add_parser("download-model", help="fetch a detector (YOLOv4 cfg, weights, coco.names)")
    p.add_argument("model", choices=["yolov4"])
    p.add_argument("--to", default="models", help="directory (default: models)")
    p.set_defaults(func=_download_model)


def _detect(args: argparse.Namespace) -> int:
    import time

    import cv2
    from tqdm.auto import tqdm

    from advslam.data.tum import TumSequence
    from advslam.detect.draw import draw_detections
    from advslam.detect.loader import load_detector
    from advslam.detect.stats import detection_stats
    from advslam.errors import ConfigError
    from advslam.core.provenance import atomic_write_json, provenance, sequence_checksum

    seq = TumSequence(args.seq_dir, max_frames=args.max_frames)
    det = load_detector(args.detector, conf_threshold=args.conf, nms_threshold=args.nms)
    if args.draw and not 0 <= args.draw_frame < len(seq):
        raise ConfigError(f"--draw-frame {args.draw_frame} is outside the sequence's {len(seq)} frames")
    per_frame, times = [], []
    for frame in tqdm(seq, desc="detect", unit="frame"):
        cached = det.cacheable and det.cache_path(frame.rgb).is_file()
        t0 = time.perf_counter()
        dets = det.detect_frame(frame)
        if not cached:
            times.append(time.perf_counter() - t0)
        per_frame.append(dets)
        if args.draw and frame.index == args.draw_frame:
            img = draw_detections(frame.rgb, dets)
            if not cv2.imwrite(args.draw, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise ConfigError(f"--draw {args.draw}: OpenCV cannot write this file (directory? extension?)")
    stats = detection_stats(per_frame, (seq.camera.width, seq.camera.height))
    stats["ms_per_frame"] = 1000 * sum(times) / len(times) if times else None
    stats["frames_computed"] = len(times)
    print(f"sequence                     {seq.name} ({stats['frames']} frames)")
    print(f"detector                     {det.spec}")
    print(f"frames with >= 1 detection   {stats['frames_with_detection_pct']:.1f} %")
    print(f"mean box area (all frames)   {stats['mean_box_area_pct']:.1f} % of pixels")
    print(f"mean box area (with boxes)   {stats['mean_box_area_pct_detected']:.1f} % of pixels")
    print(f"detections per frame         {stats['mean_detections']:.2f}")
    print("classes                      " + ", ".join(f"{k} {v}" for k, v in stats["classes"].items()))
    if times:
        print(f"time per frame               {stats['ms_per_frame']:.1f} ms ({len(times)} frames run, "
              f"the rest cached)")
    if args.out:
        atomic_write_json(args.out, {"stats": stats, "per_frame": [[d.to_dict() for d in ds] for ds in per_frame],
                                     "timestamps": [float(t) for t in seq.timestamps],
                                     "provenance": provenance(det.params(),
                                                              {"sequence": sequence_checksum(seq.root)})})
        print(f"wrote {args.out}")
    return 0


def _download_model(args: argparse.Namespace) -> int:
    from advslam.detect.download import download_model

    print(download_model(args.model, args.to))
    return 0
