"""Benchmark: what an attacked frame costs beside a clean one (issue 29), and where the time goes.

For one sequence, front end and profile, in one process and side by side: the clean run, the luma-matched noise
control, FGSM from the MobileNetV2 TFLite with the perturbation bank cold (an empty cache) and then warm (a
second ε: the same gradients, read back), FGSM on every other frame (Rate 1/2) with the bank warm, and the
white-box PGD-10 on the front end's own match loss (random start). The clean run twice more: with the
recorded frames' features read from the feature cache (:mod:`advslam.slam.feature_cache`, filled by the
warm-up), and once more at the end with them computed afresh, like the first, to bracket the host's drift. Every
attacked run shares recorded frames' features too (the default), which matters only where a schedule leaves
frames unattacked. Each run is the whole ``advslam attack``/``baseline`` work (``run_experiment``: the surrogate loaded,
frames read, perturbed, tracked, evaluated, written), and each is split per frame into

- ``gradient``: the bank's surrogate work (forward + backward passes),
- ``attack``: the rest of perturbing a frame (noise, the bank's reads, applying it, its image statistics),
- ``front end``, ``tracking`` (matching, pose, the state machine), ``odometry``, ``BA`` (from ``frames.csv``),
- ``other``: the rest of the run's wall time (reading images, start-up, evaluation, writing),

and as a ratio of its wall time to the clean run's (the mean of a clean run before and one after the others;
start-up is paid once, before them), so a noisy host still compares. With the front end a frame ahead (the
default for every schedule but Time-Adaptive) its time overlaps tracking's, so the stages then sum to more than
the wall time and ``other`` goes negative: read the wall times; ``--no-prefetch`` gives a clean split. The last
column is the limit an attack could reach by making its gradients free: its gradient count x the surrogate's
measured forward + backward time on one frame, per frame.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/attack_cost.py [SEQ] [--frames 20] [--start 0] [--features xfeat]
[--profile full] [--device cpu] [--skip whitebox ...]``. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from advslam.attacks.config import AttackConfig
from advslam.study.experiment import run_experiment
from advslam.study.notebook import resolve_sequence, resolve_surrogate

STAGES = {"front end": ["t_features"], "tracking": ["t_matching", "t_pnp"], "odometry": ["t_odometry"],
          "BA": ["t_ba"]}


def runs(features: str) -> dict[str, tuple[AttackConfig, str, bool]]:
    """name -> (attack, cache, shared features): the cache each run sees (``cold``: a fresh one; ``shared``: the
    FGSM runs'), and whether recorded frames' features come from the feature cache (warmed before the first
    run). The clean runs that every ratio divides by compute their features afresh, as the attacked frames must."""
    mnv2 = resolve_surrogate("default")
    return {
        "clean": (AttackConfig(), "shared", False),
        "clean, features shared": (AttackConfig(), "shared", True),
        "noise": (AttackConfig(method="noise", eps=0.10, channels="shared", seed=0), "shared", True),
        "fgsm cold": (AttackConfig(method="fgsm", surrogate=mnv2, eps=0.10), "shared", True),
        "fgsm warm": (AttackConfig(method="fgsm", surrogate=mnv2, eps=0.15), "shared", True),
        # every other frame attacked (bank warm), the rest recorded: their features come from the cache
        "rate 1/2 fgsm warm, features shared": (AttackConfig(method="fgsm", surrogate=mnv2, eps=0.10,
                                                             schedule="rate", rate="1/2"), "shared", True),
        "whitebox pgd-10": (AttackConfig(method="pgd", surrogate=f"feature:{features}:match", eps=0.03, steps=10,
                                         random_start=True, seed=0), "cold", True),
        "clean again": (AttackConfig(), "shared", False),  # brackets the others: the host's drift shows here
    }


def surrogate_pass_s(spec: str, resolution: str, rgb, device: str = "cpu", repeats: int = 3) -> tuple[float, float]:
    """(seconds to load the surrogate, median seconds of one forward + backward pass on the frame ``rgb``)."""
    import torch

    from advslam.attacks.base import to_tensor
    from advslam.attacks.surrogates import load_surrogate

    t = time.perf_counter()
    sur = load_surrogate(spec, resolution=resolution, device=device)
    load_s = time.perf_counter() - t
    x0 = to_tensor(rgb[None], device)
    ctx = sur.prepare(x0)
    times = []
    for _ in range(repeats + 1):
        x = x0.clone().requires_grad_(True)
        t = time.perf_counter()
        sur.loss(x, ctx).sum().backward()
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return load_s, statistics.median(times[1:])  # the first pass warms the allocator and the kernels


def split(out: Path, wall: float, n: int) -> dict[str, float]:
    """Per-frame seconds by stage of one finished run directory."""
    frames = pd.read_csv(out / "frames.csv")
    row = {name: float(frames[cols].to_numpy().sum()) / n for name, cols in STAGES.items()}
    attack_csv = out / "attack.csv"
    summary = json.loads((out / "run.json").read_text())["summary"]
    attack = 0.0
    if attack_csv.is_file():
        att = pd.read_csv(attack_csv)
        attack = float(att["t_attack_s"].fillna(0).sum()) / n if "t_attack_s" in att else 0.0
    row["gradient"] = float(summary.get("gradient_s", 0.0)) / n
    row["attack"] = max(attack - row["gradient"], 0.0)
    row["other"] = wall / n - sum(row.values())
    row["gradients"] = int(summary.get("gradients", 0))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", nargs="?", default="fr1_xyz_head150", help="TUM sequence directory or name")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--profile", default="full")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--skip", nargs="*", default=[], help="run names to leave out (e.g. 'whitebox pgd-10')")
    ap.add_argument("--no-prefetch", action="store_true",
                    help="every run with its front end in line (as before issue 29), not a frame ahead")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    seq = resolve_sequence(args.seq)
    overrides = {"profile": args.profile} if args.profile != "full" else None
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Start-up once, outside every figure (imports, the front end's weights, the BA worker's first start),
        # which also fills the feature cache with the recorded frames (the cache lives under ADVSLAM_CACHE).
        os.environ["ADVSLAM_FEATURE_CACHE"] = "1"
        for cache in ("shared", "cold"):
            os.environ["ADVSLAM_CACHE"] = str(tmp / f"cache-{cache}")
            run_experiment(seq, AttackConfig(), tmp / f"warm-up-{cache}", features=args.features,
                           max_frames=args.frames, start=args.start, slam_overrides=overrides, progress=False,
                           force=True)
        for name, (attack, cache, shared) in runs(args.features).items():
            if name in args.skip:
                continue
            os.environ["ADVSLAM_CACHE"] = str(tmp / f"cache-{cache}")
            os.environ["ADVSLAM_FEATURE_CACHE"] = "1" if shared else "0"
            out = tmp / name.replace(" ", "_")
            t = time.perf_counter()
            res = run_experiment(seq, attack, out, features=args.features, max_frames=args.frames, start=args.start,
                                 slam_overrides=overrides, device=args.device, progress=False, force=True,
                                 prefetch=False if args.no_prefetch else None)
            wall = time.perf_counter() - t
            n = int(res.metrics["n_frames_input"]) if "n_frames_input" in res.metrics else args.frames
            row = split(out, wall, n)
            row["wall_s"] = wall
            if row["gradients"] and attack.surrogate:
                from advslam.data.tum import TumSequence

                rgb = TumSequence(seq, start=args.start, max_frames=1)[0].rgb
                row["fb_s"] = surrogate_pass_s(attack.surrogate, attack.resolution, rgb, args.device)[1]
                row["limit_s_per_frame"] = row["gradients"] * row["fb_s"] / n
            table[name] = row
            print(f"{name}: {wall:.1f} s", flush=True)
    clean = statistics.mean(table[k]["wall_s"] for k in ("clean", "clean again") if k in table)
    df = pd.DataFrame(table).T
    df["x_clean"] = df["wall_s"] / clean
    cols = ["wall_s", "x_clean", "gradient", "attack", "front end", "tracking", "odometry", "BA", "other",
            "gradients", *(c for c in ("fb_s", "limit_s_per_frame") if c in df)]
    print(f"\n{seq.name}, {args.frames} frames from {args.start}, {args.features}/{args.profile}, "
          f"{args.device}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"{'front end in line' if args.no_prefetch else 'front end a frame ahead'} (per-frame seconds by stage)")
    print(df[cols].to_string(float_format=lambda v: f"{v:.3f}"))
    print(json.dumps({"sequence": seq.name, "frames": args.frames, "start": args.start, "features": args.features,
                      "profile": args.profile, "device": args.device, "prefetch": not args.no_prefetch,
                      "runs": {k: {c: float(v[c]) for c in cols if c in v and pd.notna(v[c])}
                               for k, v in df.iterrows()}}))


if __name__ == "__main__":
    main()
