"""``advslam attack``, ``advslam baseline`` and ``advslam demo``."""

from __future__ import annotations

import argparse
import json


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("seq_dir")
    p.add_argument("--features", default="xfeat", help="SLAM front end: xfeat, aliked, disk, orb")
    p.add_argument("--out", required=True, help="output directory of the run")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--force", action="store_true", help="redo even if a finished run with these parameters exists")
    p.add_argument("--no-progress", action="store_true")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("attack", help="one attacked SLAM run: bank (cached) -> schedule -> SLAM, online")
    _common(p)
    p.add_argument("--surrogate", default=None, help="timm:NAME, random:NAME, tflite:PATH, feature:NAME")
    p.add_argument("--method", required=True, choices=["fgsm", "pgd", "mifgsm", "difgsm", "noise"])
    p.add_argument("--eps", type=float, required=True)
    p.add_argument("--targeted", action="store_true")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--alpha", type=float, default=None, help="PGD step (default eps/4)")
    p.add_argument("--random-start", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--block", type=int, default=1, help="noise control: constant over BxB blocks")
    p.add_argument("--channels", default="independent", choices=["independent", "shared"])
    p.add_argument("--resolution", default="native", choices=["native", "resize"])
    p.add_argument("--schedule", default="all", choices=["all", "rate", "time", "spatial"])
    p.add_argument("--rate", default=None, help="rate schedule: F = 1, 1/2, ..., 1/7")
    p.add_argument("--phase", type=int, default=0)
    p.add_argument("--window", type=int, default=None, help="time schedule: moving-average window")
    p.add_argument("--signal", default="work", choices=["wall", "work"])
    p.add_argument("--detector", default=None, help="darknet:CFG:WEIGHTS, onnx:PATH or oracle")
    p.add_argument("--modality", default="rgb", choices=["rgb", "depth", "rgbd"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--save-frames", action="store_true", help="also write the attacked frames (TUM layout)")
    p.set_defaults(func=_attack)

    p = sub.add_parser("baseline", help="the same run with no attack")
    _common(p)
    p.set_defaults(func=_baseline)

    p = sub.add_parser("demo", help="offline demo: synthetic sequence, baseline vs one attack")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--out", default="reports/demo")
    p.set_defaults(func=_demo)


def _run(args: argparse.Namespace, attack) -> int:
    from advslam.experiment import run_experiment

    res = run_experiment(args.seq_dir, attack, args.out, features=args.features, max_frames=args.max_frames,
                         start=args.start, force=args.force, progress=not args.no_progress,
                         save_frames=getattr(args, "save_frames", False), device=getattr(args, "device", "cpu"))
    keys = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "n_frames", "fps")
    print(json.dumps({"label": res.run["label"], "cached": res.cached,
                      **{k: res.metrics.get(k) for k in keys}, **res.run["summary"]}))
    return 0


def _attack(args: argparse.Namespace) -> int:
    from advslam.experiment import AttackConfig

    attack = AttackConfig(method=args.method, surrogate=args.surrogate, eps=args.eps, targeted=args.targeted,
                          steps=args.steps, alpha=args.alpha, random_start=args.random_start, seed=args.seed,
                          block=args.block, channels=args.channels, resolution=args.resolution,
                          schedule=args.schedule, rate=args.rate, phase=args.phase, window=args.window,
                          signal=args.signal, detector=args.detector, modality=args.modality)
    return _run(args, attack)


def _baseline(args: argparse.Namespace) -> int:
    from advslam.experiment import AttackConfig

    return _run(args, AttackConfig())


def _demo(args: argparse.Namespace) -> int:
    from advslam.demo import run_demo

    run_demo(frames=args.frames, out=args.out)
    return 0
