"""``advslam attack``, ``advslam baseline`` and ``advslam demo``.

Choices and help come from the registries (methods, schedules, front ends), defaults from the classes that
own them: an option left out here is ``None`` and takes that class's default.
"""

from __future__ import annotations

import argparse

from advslam.attacks import RESOLUTIONS
from advslam.attacks.config import MODALITIES
from advslam.attacks.registry import METHODS
from advslam.attacks.schedules import SCHEDULES, SIGNALS
from advslam.attacks.surrogates import SURROGATE_HELP
from advslam.core.cliargs import add_frame_range, non_negative, positive
from advslam.detect.loader import DETECTOR_HELP
from advslam.core.jsonio import dumps
from advslam.slam.cli import add_system_args, system_overrides


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("seq_dir")
    add_system_args(p)
    p.add_argument("--out", required=True, help="output directory of the run (replaced whole when it holds a "
                                                "previous run; anything else is refused)")
    add_frame_range(p)
    p.add_argument("--force", action="store_true", help="redo even if a finished run with these parameters exists")
    p.add_argument("--no-progress", action="store_true")


def register(sub: argparse._SubParsersAction) -> None:
    methods = "; ".join(f"{m.name}: {m.summary}" for m in METHODS.values())
    p = sub.add_parser("attack", help="one attacked SLAM run: bank (cached) -> schedule -> SLAM, online")
    _common(p)
    p.add_argument("--surrogate", default=None, help=SURROGATE_HELP)
    p.add_argument("--method", required=True, choices=list(METHODS), help=methods)
    p.add_argument("--eps", type=float, required=True, help="L-infinity budget on images in [0, 1]")
    p.add_argument("--targeted", action="store_true", help="random target label per frame (seeded by --seed)")
    p.add_argument("--steps", type=positive, default=None, help="iterations of an iterative method (its default: 10)")
    p.add_argument("--alpha", type=float, default=None, help="step of an iterative method (its default)")
    p.add_argument("--random-start", action="store_true", help="iterative methods: uniform start in the eps-ball")
    p.add_argument("--warm-start", action="store_true",
                   help="pgd: start each attacked frame from the previous attacked frame's perturbation")
    p.add_argument("--adaptive", action="store_true",
                   help="the attacker differentiates through the SLAM's --defense: BPDA (straight-through) where it "
                        "is not differentiable, EOT where it is randomised")
    p.add_argument("--eot", type=positive, default=None,
                   help="--adaptive against a randomised defense: draws averaged per gradient (default 8)")
    p.add_argument("--seed", type=non_negative, default=0,
                   help="seeds noise, random starts, input diversity and target labels")
    p.add_argument("--block", type=positive, default=None, help="noise: constant over BxB blocks (default 1)")
    p.add_argument("--channels", default=None, choices=["independent", "shared"],
                   help="noise: signs per channel (default) or shared by R, G, B (luma-matched)")
    p.add_argument("--perturbation", default=None,
                   help="universal: the stored delta (.npz) added to every frame")
    p.add_argument("--queries", type=positive, default=None,
                   help="square: probes of the SLAM per attacked frame (default 20)")
    p.add_argument("--resolution", default="native", choices=RESOLUTIONS)
    p.add_argument("--schedule", default="all", choices=list(SCHEDULES))
    p.add_argument("--rate", default=None, help="rate schedule: F = 1, 1/2, ..., 1/7")
    p.add_argument("--phase", type=non_negative, default=None, help="rate schedule: first attacked frame")
    p.add_argument("--window", type=positive, default=None, help="time schedule: moving-average window")
    p.add_argument("--signal", default=None, choices=SIGNALS, help="time schedule: SLAM time signal")
    p.add_argument("--detector", default=None, help=f"spatial schedules: {DETECTOR_HELP}")
    p.add_argument("--count", type=non_negative, default=None,
                   help="random schedule (the time schedule's control): frames to attack")
    p.add_argument("--modality", default="rgb", choices=MODALITIES)
    p.add_argument("--device", default="cpu", help="where the surrogate's gradients are computed: cpu, cuda[:N], "
                                                    "or auto (a CUDA GPU when there is one); recorded in run.json")
    p.add_argument("--save-frames", action="store_true", help="also write the attacked frames (TUM layout)")
    p.set_defaults(func=_attack)

    p = sub.add_parser("baseline", help="the same run with no attack")
    _common(p)
    p.set_defaults(func=_baseline)

    p = sub.add_parser("demo", help="offline demo: synthetic sequence, baseline vs one attack")
    p.add_argument("--frames", type=positive, default=120)
    p.add_argument("--out", default="reports/demo")
    p.set_defaults(func=_demo)


def _run(args: argparse.Namespace, attack) -> int:
    from advslam.study.experiment import run_experiment

    res = run_experiment(args.seq_dir, attack, args.out, features=args.features, max_frames=args.max_frames,
                         start=args.start, slam_overrides=system_overrides(args) or None, force=args.force,
                         progress=not args.no_progress,
                         save_frames=getattr(args, "save_frames", False), device=getattr(args, "device", "cpu"))
    keys = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "n_frames", "fps")
    print(dumps({"label": res.run["label"], "cached": res.cached,
                 **{k: res.metrics.get(k) for k in keys}, **res.run["summary"]}))
    return 0


def _attack(args: argparse.Namespace) -> int:
    from advslam.attacks.config import AttackConfig

    attack = AttackConfig(method=args.method, surrogate=args.surrogate, eps=args.eps, targeted=args.targeted,
                          steps=args.steps, alpha=args.alpha, random_start=args.random_start,
                          warm_start=args.warm_start, adaptive=args.adaptive, eot=args.eot, seed=args.seed,
                          block=args.block, channels=args.channels,
                          perturbation=args.perturbation, queries=args.queries, resolution=args.resolution,
                          schedule=args.schedule, rate=args.rate, phase=args.phase, window=args.window,
                          signal=args.signal, detector=args.detector, count=args.count,
                          modality=args.modality)
    return _run(args, attack)


def _baseline(args: argparse.Namespace) -> int:
    from advslam.attacks.config import AttackConfig

    return _run(args, AttackConfig())


def _demo(args: argparse.Namespace) -> int:
    from advslam.study.demo import run_demo

    run_demo(frames=args.frames, out=args.out)
    return 0
