"""``advslam bank build``: fill the perturbation bank for a sequence."""

from __future__ import annotations

import argparse
import json

from advslam.attacks import STUDY_EPS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bank", help="the perturbation bank (cached surrogate perturbations)")
    bsub = p.add_subparsers(dest="bank_command", required=True)
    b = bsub.add_parser("build", help="compute and cache the perturbations of a sequence's frames")
    b.add_argument("seq_dir", metavar="SEQ_DIR", help="TUM sequence directory")
    b.add_argument("--surrogate", required=True,
                   help="surrogate spec: timm:NAME, random:NAME, tflite:PATH, feature:NAME")
    b.add_argument("--weights", default=None, help="checkpoint file for a timm: surrogate")
    b.add_argument("--method", default="fgsm", choices=("fgsm", "pgd", "mifgsm", "difgsm"))
    b.add_argument("--eps", type=float, nargs="+", default=list(STUDY_EPS),
                   help="L-infinity budgets in [0, 1] (default: the study's %(default)s)")
    b.add_argument("--steps", type=int, default=None, help="iterations of pgd/mifgsm/difgsm (default 10)")
    b.add_argument("--alpha", type=float, default=None, help="step size (default 2.5 eps / steps for pgd)")
    b.add_argument("--targeted", action="store_true", help="random target label per frame")
    b.add_argument("--target-seed", type=int, default=0, help="seed of the per-frame target labels")
    b.add_argument("--random-start", action="store_true", help="uniform random start in the eps-ball")
    b.add_argument("--seed", type=int, default=0, help="seed of random starts / input diversity")
    b.add_argument("--resolution", default="native", choices=("native", "resize"))
    b.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    b.add_argument("--max-frames", type=int, default=None)
    b.add_argument("--batch-size", type=int, default=4)
    b.add_argument("--cache", default=None, help="bank root (default: $ADVSLAM_CACHE/bank)")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=_build)


def _build(args: argparse.Namespace) -> int:
    import torch

    from advslam.attacks.bank import PerturbationBank
    from advslam.attacks.surrogates import load_surrogate
    from advslam.data.tum import TumSequence

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    seq = TumSequence(args.seq_dir, max_frames=args.max_frames)
    sur = load_surrogate(args.surrogate, resolution=args.resolution, weights=args.weights, device=device)
    bank = PerturbationBank(sur, cache_root=args.cache, device=device, batch_size=args.batch_size)
    stats = bank.build(seq, args.method, args.eps, steps=args.steps, alpha=args.alpha, targeted=args.targeted,
                       target_seed=args.target_seed, random_start=args.random_start, seed=args.seed,
                       progress=not args.no_progress)
    print(json.dumps(stats))
    return 0
