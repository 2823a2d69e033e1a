"""Train the bag-of-words vocabularies shipped in ``advslam/slam/data/vocab_<front end>.npz``.

Every vocabulary is trained on real TUM frames of fr1_xyz (the shared 150-frame head) only, so that fr1_rpy's
head stays unseen: the loop-closure tests recognise places in fr1_rpy with a vocabulary that never saw it.
The float CNN front ends and ORB run on every frame (xfeat ~0.1 s a frame on CPU); aliked and disk are
several times slower on CPU and are trained on every 5th frame. The vocabulary tree is 10-ary, 4 levels
(up to 10^4 words) for the 64-dim xfeat and the 32-byte ORB descriptors, 3 levels (10^3 words) for the
128-dim aliked / disk ones, which keeps the four files at about 2 MB together.

Usage: ``python benchmarks/train_vocabulary.py [--features xfeat orb aliked disk] [--seq DIR ...]``; each
file records its provenance (this command, the frames, the sequence checksums, the git sha). The last line
is one JSON object: words and bytes per front end.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from advslam.errors import SlamError
from advslam.core.paths import shared_dir
from advslam.slam import vocabulary

XYZ_HEAD = "data/tum/rgbd_dataset_freiburg1_xyz_head150"
#: front end -> (frame stride, tree levels)
PLAN = {"xfeat": (1, 4), "orb": (1, 4), "aliked": (5, 3), "disk": (5, 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--features", nargs="+", default=list(PLAN), choices=list(PLAN))
    ap.add_argument("--seq", nargs="+", default=None, help=f"training sequences (default: shared {XYZ_HEAD})")
    args = ap.parse_args(argv)
    seqs = args.seq
    if seqs is None:
        root = shared_dir()
        if root is None or not (root / XYZ_HEAD).is_dir():
            raise SlamError(f"{XYZ_HEAD} not found under ADVSLAM_SHARED; set it or pass --seq DIR")
        seqs = [str(root / XYZ_HEAD)]
    out = {}
    for name in args.features:
        stride, levels = PLAN[name]
        vocabulary.main([*seqs, "--features", name, "--stride", str(stride), "--levels", str(levels)])
        path = vocabulary.vocabulary_path(name)
        out[name] = {"words": vocabulary.Vocabulary.load(path).n_words, "bytes": Path(path).stat().st_size}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
