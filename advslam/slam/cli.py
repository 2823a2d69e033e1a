"""``advslam slam``: run the CNN-feature RGB-D SLAM on a TUM sequence."""

from __future__ import annotations

import argparse

from advslam.core.cliargs import add_frame_range, positive
from advslam.core.jsonio import dumps
from advslam.slam.features import FEATURES
from advslam.slam.profiles import PROFILES


def add_system_args(p: argparse.ArgumentParser) -> None:
    """The options that select the attacked system, one group for ``slam``, ``baseline`` and ``attack``."""
    g = p.add_argument_group("the attacked system")
    g.add_argument("--features", default="xfeat", choices=FEATURES, help="SLAM front end (default %(default)s)")
    g.add_argument("--profile", default="full", choices=list(PROFILES),
                   help="back end: full (local map + dense refinement + BA), orbslam2 (features only: the study's "
                        "GCN-SLAM class), vo (frame-to-keyframe, no relocalisation) (default %(default)s)")
    g.add_argument("--global-shutter", action="store_true",
                   help="take frames as recorded, without rectifying a rolling shutter (the camera's readout_s; "
                        "SlamConfig.rolling_shutter=False)")
    from advslam.defenses import defense_help

    g.add_argument("--defense", default=None, metavar="SPEC",
                   help=f"an input defense on every RGB frame before the SLAM sees it: {defense_help()}, joined with "
                        "+ (e.g. jpeg:75+median:3; SlamConfig.defense)")


def system_overrides(args: argparse.Namespace) -> dict:
    """:class:`~advslam.slam.config.SlamConfig` fields the system options set away from their defaults (the
    front end aside): a run with the defaults keeps the run key it had before the options existed."""
    out = {}
    if args.profile != "full":
        out["profile"] = args.profile
    if args.global_shutter:
        out["rolling_shutter"] = False
    if getattr(args, "defense", None) not in (None, "", "none"):
        out["defense"] = args.defense
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("slam", help="run RGB-D SLAM on a TUM sequence; writes frames.csv, trajectory.txt, "
                                    "metrics.json")
    p.add_argument("seq_dir", help="TUM RGB-D sequence directory")
    p.add_argument("--out", required=True, help="output directory")
    add_system_args(p)
    add_frame_range(p)
    p.add_argument("--top-k", type=positive, default=1000, help="keypoints per frame")
    p.add_argument("--threshold", type=float, default=None, help="detection threshold (front-end default)")
    p.add_argument("--no-pnp", action="store_true", help="ablation: dense odometry only (overrides --profile)")
    p.add_argument("--no-odometry", action="store_true", help="ablation: PnP only (overrides --profile)")
    p.add_argument("--no-ba", action="store_true", help="ablation: no bundle adjustment (overrides --profile)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--live", action="store_true",
                   help="faster, not bit-reproducible: the dense odometry on every core (deterministic=False)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_slam)


def _slam(args: argparse.Namespace) -> int:
    from advslam.data.tum import TumSequence
    from advslam.core.rundir import check_output_dir, staged
    from advslam.slam.config import SlamConfig
    from advslam.slam.run import SLAM_OUTPUTS, run_slam

    check_output_dir(args.out, SLAM_OUTPUTS)
    seq = TumSequence(args.seq_dir, start=args.start, max_frames=args.max_frames)
    kw = {}
    if args.no_pnp:
        kw["odom_iterations"] = (20, 10, 5)  # without a PnP start the odometry needs Open3D's full pyramid
    # A switch not given on the command line is the profile's.
    if args.no_odometry:
        kw["use_odometry"] = False
    if args.no_ba:
        kw["use_ba"] = False
    config = SlamConfig(features=args.features, top_k=args.top_k, threshold=args.threshold, use_pnp=not args.no_pnp,
                        seed=args.seed, deterministic=not args.live, **system_overrides(args), **kw)
    # Staged: a failed rerun leaves the previous run whole, never a new frames.csv beside an old trajectory.
    with staged(args.out, SLAM_OUTPUTS) as tmp:
        # The front end runs a frame ahead: nothing here reacts to a record, and the result is the same.
        # No feature cache: a run of the SLAM alone reports its own speed (fps), not a cache's.
        result = run_slam(seq, seq.camera, config, out_dir=tmp, progress=not args.no_progress, prefetch=True)
    shown = {k: v for k, v in result.metrics.items() if k not in ("config", "provenance")}
    print(dumps(shown, indent=2, sort_keys=True, default=str))
    return 0
