"""Benchmark: perturbation-bank build speed per surrogate, and the bank against torchattacks on the study's
5-eps FGSM sweep.

1. frames/s of ``PerturbationBank.build(..., "fgsm", STUDY_EPS)`` (cold cache) at 640x480 for each surrogate
   (the real TFLite MobileNetV2 when the shared assets are present; random-weight timm networks stand in for
   the study's ImageNet classifiers - weights do not change the cost), native and resize.
2. The 5-eps FGSM sweep, side by side on the same frames and surrogate: torchattacks.FGSM called once per eps
   per frame (plus one forward per frame for the clean top-1 it needs as label) against the bank (one gradient
   per frame, five budgets derived). Both produce the same five uint8 adversarial frames per frame.

The last output line is one JSON object: ``speedup_vs_torchattacks``, ``frames_per_s`` (by surrogate@res) and
the details. Usage: ``python benchmarks/attack_bank.py [--frames 4] [--surrogates ...] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time

import numpy as np
import torch

from advslam.attacks.apply import apply_perturbation
from advslam.attacks.bank import PerturbationBank
from advslam.attacks.base import STUDY_EPS, to_tensor
from advslam.attacks.surrogates import load_surrogate
from advslam.core.paths import shared_dir

logger = logging.getLogger("benchmarks.attack_bank")

XYZ_HEAD = "data/tum/rgbd_dataset_freiburg1_xyz_head150"
MOBILENET_V2 = "models/imagenet/mobilenet_v2_1.0_224_quant.tflite"
RANDOM_SURROGATES = ["random:mobilenetv2_100", "random:densenet121", "random:inception_resnet_v2"]


def load_frames(n: int) -> tuple[list[np.ndarray], str]:
    """The first n real fr1_xyz frames, or seeded random 640x480 frames without the shared assets."""
    root = shared_dir()
    if root is not None and (root / XYZ_HEAD).is_dir():
        from advslam.data.tum import TumSequence

        return [f.rgb for f in TumSequence(root / XYZ_HEAD, max_frames=n)], "tum fr1_xyz"
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(n)], "random 640x480"


def default_surrogates() -> list[str]:
    root = shared_dir()
    tfl = [f"tflite:{root / MOBILENET_V2}"] if root is not None and (root / MOBILENET_V2).is_file() else []
    return tfl + RANDOM_SURROGATES


def build_rate(spec: str, resolution: str, frames: list[np.ndarray], batch_size: int) -> dict:
    sur = load_surrogate(spec, resolution=resolution)
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: first-call allocation and kernel selection are not throughput
        PerturbationBank(sur, cache_root=f"{tmp}/warm").perturbation(frames[0], "fgsm", 0.05)
        bank = PerturbationBank(sur, cache_root=f"{tmp}/timed", batch_size=batch_size)
        t0 = time.perf_counter()
        stats = bank.build(frames, "fgsm", STUDY_EPS, progress=False)
        dt = time.perf_counter() - t0
    return {"frames_per_s": len(frames) / dt, "seconds": dt, "gradients": stats["gradients"]}


def sweep_torchattacks(sur, rgb: np.ndarray) -> tuple[float, list[np.ndarray]]:
    """One frame's 5-eps sweep with torchattacks: seconds, adversarial uint8 frames."""
    import torchattacks

    out = []
    t0 = time.perf_counter()
    x = to_tensor(rgb)
    with torch.no_grad():
        label = sur(x).argmax(1)  # TUM has no labels: attack the clean top-1
    for eps in STUDY_EPS:
        adv = torchattacks.FGSM(sur, eps=eps)(x, label)
        out.append((adv[0].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8))
    return time.perf_counter() - t0, out


def sweep_bank(bank: PerturbationBank, rgb: np.ndarray, index: int) -> tuple[float, list[np.ndarray]]:
    """One frame's 5-eps sweep through a cold bank: seconds, adversarial uint8 frames."""
    t0 = time.perf_counter()
    out = [apply_perturbation(rgb, bank.perturbation(rgb, "fgsm", eps, frame_index=index)) for eps in STUDY_EPS]
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="frames per surrogate and resolution")
    ap.add_argument("--surrogates", nargs="+", default=None)
    ap.add_argument("--resolutions", nargs="+", default=["native", "resize"])
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--sweep-surrogate", default=None,
                    help="surrogate of the side-by-side sweep (default: the first surrogate)")
    ap.add_argument("--sweep-frames", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=2, help="sweep rounds; the fastest round of each side is kept")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    surrogates = args.surrogates or default_surrogates()
    frames, source = load_frames(max(args.frames, args.sweep_frames))
    print(f"frames: {source}, {frames[0].shape[1]}x{frames[0].shape[0]}; torch threads {torch.get_num_threads()}; "
          f"cuda: {torch.cuda.is_available()} (this benchmark runs on cpu)")

    rates: dict[str, float] = {}
    for spec in surrogates:
        for res in args.resolutions:
            r = build_rate(spec, res, frames[: args.frames], args.batch_size)
            name = f"{spec.split('/')[-1] if spec.startswith('tflite:') else spec}@{res}"
            rates[name] = round(r["frames_per_s"], 4)
            print(f"bank build fgsm x{len(STUDY_EPS)} eps  {name:55s} {r['frames_per_s']:8.3f} frames/s  "
                  f"({args.frames} frames, {r['seconds']:.1f} s, {r['gradients']} gradients)")

    sweep_spec = args.sweep_surrogate or surrogates[0]
    sur = load_surrogate(sweep_spec, resolution="native")
    sweep = frames[: args.sweep_frames]
    t_ta, t_bank, same, grads = [], [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        sweep_bank(PerturbationBank(sur, cache_root=f"{tmp}/warm"), sweep[0], 0)  # first-call kernel selection
        sweep_torchattacks(sur, sweep[0])
        for r in range(args.rounds):
            # A cold bank per round (batch 1, like the torchattacks loop); the two alternate frame by frame so
            # load changes on a shared machine hit both alike.
            bank = PerturbationBank(sur, cache_root=f"{tmp}/round{r}", batch_size=1)
            ta = bk = 0.0
            for i, rgb in enumerate(sweep):
                dt, ta_out = sweep_torchattacks(sur, rgb)
                db, bank_out = sweep_bank(bank, rgb, i)
                ta, bk = ta + dt, bk + db
                # near-zero gradients may take another sign under torchattacks' mean-reduced loss
                same += [float(np.mean(a == b)) for a, b in zip(ta_out, bank_out)]
            t_ta.append(ta)
            t_bank.append(bk)
            grads = bank.stats["gradients"]
    same = float(np.mean(same))
    speedup = min(t_ta) / min(t_bank)
    print(f"5-eps FGSM sweep, {len(sweep)} frames 640x480, {sweep_spec.split('/')[-1]} native: torchattacks "
          f"{min(t_ta):.2f} s ({len(sweep) * len(STUDY_EPS)} gradients), bank {min(t_bank):.2f} s ({grads} "
          f"gradients) -> speed-up {speedup:.2f}x; identical uint8 values: {same:.5f}")
    print(json.dumps({"speedup_vs_torchattacks": round(speedup, 3), "frames_per_s": rates,
                      "sweep": {"surrogate": sweep_spec.split("/")[-1], "frames": len(sweep),
                                "torchattacks_s": [round(t, 3) for t in t_ta],
                                "bank_s": [round(t, 3) for t in t_bank], "identical_values": round(same, 6)},
                      "source": source, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
