"""Benchmark: channels-last memory layout for XFeat on the CPU (issue 29, "the CPU's own levers").

Side by side in one process, alternating so a drifting host hits both alike: the white box's gradient (the match
loss ``feature:xfeat:match`` on one real frame, forward + backward) and the SLAM front end's extraction, each with
the network in PyTorch's default (contiguous) layout and in channels-last (what :mod:`advslam.attacks.feature_surrogate`
and :class:`advslam.slam.features.XFeatExtractor` use). Prints the seconds per call of both, their ratio, and how
far apart the results are (the gradient's sign agreement, the keypoints' largest difference).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/channels_last.py [SEQ] [--start 100] [--reps 6]``; the last line is one
JSON object.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import time

import numpy as np
import torch


def _timed(fn, reps: int) -> float:
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps


def main() -> None:
    from advslam.attacks.base import to_tensor
    from advslam.attacks.surrogates import load_surrogate
    from advslam.data.tum import TumSequence
    from advslam.slam.features import XFeatExtractor
    from advslam.study.notebook import resolve_sequence

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", nargs="?", default="fr1_rpy_head200")
    ap.add_argument("--start", type=int, default=100)
    ap.add_argument("--reps", type=int, default=6)
    args = ap.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    frame = TumSequence(resolve_sequence(args.seq), start=args.start, max_frames=1)[0]
    x = to_tensor(frame.rgb)

    last = load_surrogate("feature:xfeat:match")
    plain = copy.deepcopy(last).to(memory_format=torch.contiguous_format)
    ctx = last.prepare(x)

    def grad(sur):
        xx = x.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(sur.loss(xx, ctx).sum(), xx)
        return g

    g_last, g_plain = grad(last), grad(plain)
    t_plain = t_last = 0.0
    for _ in range(args.reps):  # alternating
        t_plain += _timed(lambda: grad(plain), 1)
        t_last += _timed(lambda: grad(last), 1)

    fe_last = XFeatExtractor()
    fe_plain = XFeatExtractor()
    fe_plain.model.net.to(memory_format=torch.contiguous_format)
    k_last, k_plain = fe_last._extract(frame.rgb), fe_plain._extract(frame.rgb)
    f_plain = f_last = 0.0
    for _ in range(args.reps):
        f_plain += _timed(lambda: fe_plain._extract(frame.rgb), 1)
        f_last += _timed(lambda: fe_last._extract(frame.rgb), 1)
    same = k_last.keypoints.shape == k_plain.keypoints.shape
    out = {"threads": torch.get_num_threads(), "reps": args.reps,
           "gradient_s": {"contiguous": t_plain / args.reps, "channels_last": t_last / args.reps,
                          "ratio": t_last / t_plain},
           "gradient_sign_agreement": float((g_last.sign() == g_plain.sign()).float().mean()),
           "front_end_s": {"contiguous": f_plain / args.reps, "channels_last": f_last / args.reps,
                           "ratio": f_last / f_plain},
           "keypoints_max_diff_px": float(np.abs(k_last.keypoints - k_plain.keypoints).max()) if same else None}
    print(f"white-box gradient: {out['gradient_s']['contiguous']:.3f} s contiguous, "
          f"{out['gradient_s']['channels_last']:.3f} s channels-last ({out['gradient_s']['ratio']:.2f}x); "
          f"signs agree on {100 * out['gradient_sign_agreement']:.4f} % of pixels")
    print(f"XFeat front end: {out['front_end_s']['contiguous']:.3f} s contiguous, "
          f"{out['front_end_s']['channels_last']:.3f} s channels-last ({out['front_end_s']['ratio']:.2f}x); "
          f"keypoints differ by at most {out['keypoints_max_diff_px']} px")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
