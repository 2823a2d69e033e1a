"""``advslam bank build``: fill the perturbation bank for a sequence.

Methods come from the attack registry and options left out take the method's own defaults, exactly as in
``advslam attack``, so a bank built here is what ``advslam attack`` with the same options reads.
"""

from __future__ import annotations

import argparse
import json

from advslam.attacks import STUDY_EPS
from advslam.attacks import RESOLUTIONS
from advslam.attacks.registry import GRADIENT_METHODS
from advslam.attacks.surrogates import SURROGATE_HELP
from advslam.core.cliargs import add_frame_range, non_negative, positive


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bank", help="the perturbation bank (cached surrogate perturbations)")
    bsub = p.add_subparsers(dest="bank_command", required=True)
    b = bsub.add_parser("build", help="compute and cache the perturbations of a sequence's frames")
    b.add_argument("seq_dir", metavar="SEQ_DIR", help="TUM sequence directory")
    b.add_argument("--surrogate", required=True, help=SURROGATE_HELP)
    b.add_argument("--weights", default=None, help="checkpoint file for a timm: surrogate")
    b.add_argument("--method", default="fgsm", choices=GRADIENT_METHODS)
    b.add_argument("--eps", type=float, nargs="+", default=list(STUDY_EPS),
                   help="L-infinity budgets in [0, 1] (default: the study's %(default)s)")
    b.add_argument("--steps", type=positive, default=None, help="iterations of an iterative method (its default)")
    b.add_argument("--alpha", type=float, default=None, help="step of an iterative method (its default)")
    b.add_argument("--targeted", action="store_true", help="random target label per frame (seeded by --seed)")
    b.add_argument("--random-start", action="store_true", help="uniform random start in the eps-ball")
    b.add_argument("--seed", type=non_negative, default=0,
                   help="seeds random starts, input diversity and target labels (as advslam attack --seed)")
    b.add_argument("--resolution", default="native", choices=RESOLUTIONS)
    b.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    add_frame_range(b)
    b.add_argument("--batch-size", type=positive, default=4)
    b.add_argument("--cache", default=None, help="bank root (default: $ADVSLAM_CACHE/bank)")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=_build)


def _build(args: argparse.Namespace) -> int:
    import torch

    from advslam.attacks.bank import PerturbationBank
    from advslam.attacks.registry import get_method
    from advslam.attacks.surrogates import load_surrogate
    from advslam.data.tum import TumSequence
    from advslam.attacks.surrogates import check_device

    device = str(check_device(args.device or ("cuda" if torch.cuda.is_available() else "cpu")))
    seq = TumSequence(args.seq_dir, start=args.start, max_frames=args.max_frames)
    method = get_method(args.method)
    given = {"steps": args.steps, "alpha": args.alpha, "random_start": args.random_start}
    options = {k: v for k, v in given.items() if k in method.options}
    sur = load_surrogate(args.surrogate, resolution=args.resolution, weights=args.weights, device=device)
    bank = PerturbationBank(sur, cache_root=args.cache, device=device, batch_size=args.batch_size)
    stats = bank.build(seq, args.method, args.eps, targeted=args.targeted, seed=args.seed,
                       progress=not args.no_progress, **options)
    print(json.dumps(stats))
    return 0
