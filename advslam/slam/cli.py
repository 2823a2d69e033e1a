"""``advslam slam``: run the CNN-feature RGB-D SLAM on a TUM sequence."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("slam", help="run RGB-D SLAM on a TUM sequence; writes frames.csv, trajectory.txt, "
                                    "metrics.json")
    p.add_argument("seq_dir", help="TUM RGB-D sequence directory")
    p.add_argument("--features", default="xfeat", choices=["xfeat", "aliked", "disk", "orb"])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--top-k", type=int, default=1000, help="keypoints per frame")
    p.add_argument("--threshold", type=float, default=None, help="detection threshold (front-end default)")
    p.add_argument("--no-pnp", action="store_true", help="ablation: dense odometry only")
    p.add_argument("--no-odometry", action="store_true", help="ablation: PnP only")
    p.add_argument("--no-ba", action="store_true", help="ablation: no bundle adjustment")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--live", action="store_true",
                   help="faster, not bit-reproducible: the dense odometry on every core (deterministic=False)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_slam)


def _slam(args: argparse.Namespace) -> int:
    from advslam.data.tum import TumSequence
    from advslam.slam.pipeline import SlamConfig, run_slam

    seq = TumSequence(args.seq_dir, start=args.start, max_frames=args.max_frames)
    kw = {}
    if args.no_pnp:
        kw["odom_iterations"] = (20, 10, 5)  # without a PnP start the odometry needs Open3D's full pyramid
    config = SlamConfig(features=args.features, top_k=args.top_k, threshold=args.threshold,
                        use_pnp=not args.no_pnp, use_odometry=not args.no_odometry, use_ba=not args.no_ba,
                        seed=args.seed, deterministic=not args.live, **kw)
    result = run_slam(seq, seq.camera, config, out_dir=args.out, progress=not args.no_progress)
    shown = {k: v for k, v in result.metrics.items() if k not in ("config", "provenance")}
    print(json.dumps(shown, indent=2, sort_keys=True, default=str))
    return 0
