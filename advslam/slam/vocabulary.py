"""Bag of visual words for place recognition, DBoW2-style, for every front end's descriptors.

A vocabulary is a hierarchical k-means tree (``branching`` children per node, ``levels`` deep, DBoW2's layout)
trained on real frames; its leaves are the words. A descriptor is quantised by descending the tree to the
nearest child at each level. An image's bag of words is its term-frequency vector weighted by each word's
inverse document frequency over the training frames (TF-IDF) and L1-normalised; two bags are compared with
DBoW2's L1 score ``1 - |a - b|_1 / 2`` (1 = same words in the same proportions, 0 = no word in common).

Float descriptors (xfeat / aliked / disk, L2-normalised) are clustered by k-means under the Euclidean
distance. ORB's binary descriptors are clustered by k-means on their unpacked bits (Euclidean distance on
bits is the square root of the Hamming distance) and each centre is then binarised at 0.5, which is the
bitwise majority of its members: DBoW2's k-majority update; quantisation then uses Hamming distance. This
keeps one library k-means (:func:`scipy.cluster.vq.kmeans2`, seeded) for both kinds instead of a
hand-written k-medoids, and the centres stay 32-byte ORB descriptors.

Trained vocabularies ship in ``advslam/slam/data/vocab_<front end>.npz`` with their provenance (script,
frames, their checksum, git sha). Train one with::

    python -m advslam.slam.vocabulary --features xfeat SEQ_DIR [SEQ_DIR ...] [--stride 1] [--max-frames N]

(``benchmarks/train_vocabulary.py`` trains the shipped set.)

ORB-SLAM2: DBoW2's ``ORBVocabulary`` and the scoring of ``KeyFrameDatabase``. Departs: one vocabulary per
front end, trained on TUM frames with scipy's k-means, instead of the one ORB vocabulary trained offline on
another image set.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from advslam.errors import SlamError

logger = logging.getLogger(__name__)

#: Bump when the file layout changes; older files are refused with a message to retrain.
VOCAB_FORMAT = 1
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


def vocabulary_path(features: str) -> Path:
    """Where the shipped vocabulary of a front end lives (inside the package)."""
    return Path(str(resources.files("advslam.slam") / "data" / f"vocab_{features}.npz"))


@dataclass(frozen=True)
class BowVector:
    """A sparse, L1-normalised TF-IDF bag of words: sorted word ids and their weights."""

    words: np.ndarray  #: (n,) int32, sorted, unique
    weights: np.ndarray  #: (n,) float64, sum 1 (empty when the image had no informative word)

    def __len__(self) -> int:
        return len(self.words)


def l1_score(a: BowVector, b: BowVector) -> float:
    """DBoW2's L1 score of two L1-normalised bags: ``1 - |a - b|_1 / 2``, in [0, 1].

    Computed over the common words only: ``|a - b|_1 = 2 - sum_common (|a_i| + |b_i| - |a_i - b_i|)``.
    """
    _, ia, ib = np.intersect1d(a.words, b.words, assume_unique=True, return_indices=True)
    if not len(ia):
        return 0.0
    wa, wb = a.weights[ia], b.weights[ib]
    return float(0.5 * np.sum(wa + wb - np.abs(wa - wb)))


@dataclass
class Vocabulary:
    """A trained vocabulary tree; :meth:`bow` turns an image's descriptors into its bag of words."""

    features: str
    binary: bool
    centers: np.ndarray  #: (n_nodes, D) float32, or (n_nodes, 32) uint8; node 0 is the root (no centre)
    children: np.ndarray  #: (n_nodes, branching) int32 child node ids, -1 = none (a leaf has none)
    word: np.ndarray  #: (n_nodes,) int32 word id of each leaf, -1 for inner nodes
    idf: np.ndarray  #: (n_words,) float64 inverse document frequency over the training frames
    provenance: dict = field(default_factory=dict)

    @property
    def n_words(self) -> int:
        return len(self.idf)

    @property
    def dim(self) -> int:
        return self.centers.shape[1]

    # ------------------------------------------------------------------ quantisation
    def _distances(self, desc: np.ndarray, cand: np.ndarray) -> np.ndarray:
        """(N, k) distances of each descriptor to its candidate children (``cand`` -1 = inf)."""
        c = self.centers[np.maximum(cand, 0)]  # (N, k, D)
        if self.binary:
            d = _POPCOUNT[np.bitwise_xor(desc[:, None, :], c)].sum(axis=2, dtype=np.int32).astype(np.float64)
        else:
            d = np.square(desc[:, None, :].astype(np.float32) - c).sum(axis=2, dtype=np.float64)
        d[cand < 0] = np.inf
        return d

    def _nearest(self, desc: np.ndarray, cand: np.ndarray, chunk: int = 8192) -> np.ndarray:
        """Index (into each row of ``cand``) of the nearest candidate, in chunks that bound the memory."""
        return np.concatenate([np.argmin(self._distances(desc[i:i + chunk], cand[i:i + chunk]), axis=1)
                               for i in range(0, len(desc), chunk)]) if len(desc) else np.zeros(0, np.int64)

    def transform(self, descriptors: np.ndarray) -> np.ndarray:
        """The word id of each descriptor (N,) int32: the leaf reached by descending to the nearest child."""
        self._check(descriptors)
        node = np.zeros(len(descriptors), np.int64)
        if not len(descriptors):
            return np.zeros(0, np.int32)
        while True:
            cand = self.children[node]  # (N, k)
            inner = (cand >= 0).any(axis=1)
            if not inner.any():
                break
            best = self._nearest(descriptors[inner], cand[inner])
            node[inner] = cand[inner][np.arange(int(inner.sum())), best]
        return self.word[node].astype(np.int32)

    def bow(self, descriptors: np.ndarray) -> BowVector:
        """The L1-normalised TF-IDF bag of words of one image's descriptors."""
        words, counts = np.unique(self.transform(descriptors), return_counts=True)
        w = counts / max(len(descriptors), 1) * self.idf[words]
        keep = w > 0  # a word present in every training frame carries no information (idf 0)
        words, w = words[keep], w[keep]
        total = w.sum()
        return BowVector(words.astype(np.int32), w / total if total > 0 else w)

    def _check(self, descriptors: np.ndarray) -> None:
        binary = descriptors.dtype == np.uint8
        if binary != self.binary or (len(descriptors) and descriptors.shape[1] != self.dim):
            raise SlamError(f"descriptors {descriptors.dtype} x {descriptors.shape[1:]} do not fit the "
                            f"{self.features} vocabulary ({'uint8' if self.binary else 'float32'} x {self.dim}); "
                            f"load the vocabulary of the front end that made them")

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Float centres as float16: halves the shipped file; quantising with them loses nothing measurable
        # (descriptor components are ~0.1, float16 keeps ~3 significant digits).
        centers = self.centers if self.binary else self.centers.astype(np.float16)
        meta = {"format": VOCAB_FORMAT, "features": self.features, "binary": self.binary,
                "provenance": self.provenance}
        with open(path, "wb") as fh:
            np.savez_compressed(fh, centers=centers, children=self.children.astype(np.int32),
                                word=self.word.astype(np.int32), idf=self.idf.astype(np.float64),
                                meta=np.array(json.dumps(meta, sort_keys=True)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Vocabulary":
        path = Path(path)
        if not path.is_file():
            raise SlamError(f"vocabulary file {path} not found; train one with "
                            f"`python -m advslam.slam.vocabulary --features NAME SEQ_DIR ...`")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in ("centers", "children", "word", "idf")}
        except (OSError, ValueError, KeyError) as e:
            raise SlamError(f"{path}: not a readable vocabulary file ({e}); retrain it") from e
        if meta.get("format") != VOCAB_FORMAT:
            raise SlamError(f"{path}: vocabulary format {meta.get('format')} (this code reads {VOCAB_FORMAT}); "
                            "retrain it with `python -m advslam.slam.vocabulary`")
        centers = arrays["centers"]
        return cls(features=meta["features"], binary=bool(meta["binary"]),
                   centers=centers if meta["binary"] else centers.astype(np.float32),
                   children=arrays["children"].astype(np.int64), word=arrays["word"],
                   idf=arrays["idf"], provenance=meta.get("provenance", {}))


def load_vocabulary(features: str, path: str | Path | None = None) -> Vocabulary:
    """The vocabulary of front end ``features``: from ``path``, else the one shipped with the package.

    A missing shipped vocabulary raises :class:`SlamError` saying how to train one (aliked and disk may be
    absent: they are slow to run on CPU over many training frames)."""
    path = Path(path) if path is not None else vocabulary_path(features)
    if not path.is_file():
        raise SlamError(f"no bag-of-words vocabulary for front end {features!r} at {path}: loop closure needs "
                        f"one. Train it with `python -m advslam.slam.vocabulary --features {features} "
                        f"SEQ_DIR ... --out {path}`, or turn loop closure off")
    vocab = Vocabulary.load(path)
    if vocab.features != features:
        raise SlamError(f"{path} is the {vocab.features!r} vocabulary, not {features!r}")
    return vocab


# ---------------------------------------------------------------------------------------------- training

def _as_points(desc: np.ndarray, binary: bool) -> np.ndarray:
    return np.unpackbits(desc, axis=1).astype(np.float32) if binary else desc.astype(np.float32)


def train_vocabulary(descriptor_sets: list[np.ndarray], features: str, branching: int = 10, levels: int = 4,
                     iterations: int = 10, seed: int = 0, provenance: dict | None = None) -> Vocabulary:
    """Hierarchical k-means over the descriptors of the training images (one array per image).

    Deterministic for a seed. A node with fewer than ``branching`` descriptors becomes a leaf. The IDF of a
    word is ``log(N / n_w)`` over the N training images, ``n_w`` of which contain it (DBoW2's weighting).
    """
    from scipy.cluster.vq import kmeans2

    sets = [d for d in descriptor_sets if len(d)]
    if not sets:
        raise SlamError(f"no descriptors to train the {features} vocabulary on (all training frames were empty)")
    binary = sets[0].dtype == np.uint8
    data = np.concatenate(sets)
    points = _as_points(data, binary)
    rng = np.random.default_rng(seed)
    centers: list[np.ndarray] = [np.zeros(data.shape[1], data.dtype)]
    children: list[list[int]] = [[]]
    probe = Vocabulary(features, binary, data[:0], np.zeros((0, branching), np.int64), np.zeros(0), np.zeros(0))

    def split(node: int, idx: np.ndarray, level: int) -> None:
        if level == levels or len(idx) < branching:
            return
        cent, _ = kmeans2(points[idx], branching, iter=iterations, minit="++", rng=rng, missing="warn")
        cent = np.unique(cent, axis=0)  # empty clusters keep duplicate centres; drop them
        cent = (cent >= 0.5).astype(np.uint8) if binary else cent.astype(np.float32)
        if binary:
            cent = np.unique(np.packbits(cent, axis=1), axis=0)
        if len(cent) < 2:
            return
        # Reassign with the distance quantisation uses (Hamming to the binarised centres for ORB), so each
        # subtree is trained on the descriptors that will descend into it.
        probe.centers = cent
        label = probe._nearest(data[idx], np.broadcast_to(np.arange(len(cent)), (len(idx), len(cent))))
        ids = []
        for c in range(len(cent)):
            ids.append(len(centers))
            centers.append(cent[c])
            children.append([])
        children[node] = ids
        for c, child in enumerate(ids):
            split(child, idx[label == c], level + 1)

    split(0, np.arange(len(data)), 0)
    n = len(centers)
    ch = np.full((n, branching), -1, np.int64)
    for i, c in enumerate(children):
        ch[i, :len(c)] = c
    leaves = np.flatnonzero((ch < 0).all(axis=1))
    word = np.full(n, -1, np.int32)
    word[leaves] = np.arange(len(leaves))
    vocab = Vocabulary(features, binary, np.stack(centers), ch, word, np.ones(len(leaves)), provenance or {})
    df = np.zeros(len(leaves))
    for d in sets:
        df[np.unique(vocab.transform(d))] += 1
    vocab.idf = np.log(len(sets) / np.maximum(df, 1))
    logger.info("%s vocabulary: %d words (%d nodes) from %d descriptors of %d images", features, len(leaves), n,
                len(data), len(sets))
    return vocab


def extract_training_descriptors(seq_dirs: list[str | Path], features: str, stride: int = 1,
                                 max_frames: int | None = None, top_k: int = 1000) -> tuple[list, dict]:
    """Descriptors of every ``stride``-th frame (at most ``max_frames`` per sequence) and their provenance."""
    from advslam.data.tum import TumSequence
    from advslam.core.provenance import sequence_checksum
    from advslam.slam.features import make_extractor

    extractor = make_extractor(features, top_k=top_k)
    sets, used = [], {}
    for d in seq_dirs:
        seq = TumSequence(d)
        idx = list(range(0, len(seq), stride))[:max_frames]
        for i in idx:
            sets.append(extractor(seq[i].rgb).descriptors)
        used[seq.name] = {"frames": f"{idx[0]}..{idx[-1]} step {stride} ({len(idx)} frames)" if idx else "none",
                          "sequence_sha256": sequence_checksum(d)}
        logger.info("%s: %d training frames from %s", features, len(idx), d)
    return sets, used


def main(argv: list[str] | None = None) -> int:
    from advslam.core.provenance import provenance

    ap = argparse.ArgumentParser(prog="python -m advslam.slam.vocabulary", description=__doc__.split("\n")[0])
    ap.add_argument("sequences", nargs="+", help="TUM sequence directories to train on")
    ap.add_argument("--features", required=True, help="front end (xfeat, aliked, disk, orb)")
    ap.add_argument("--stride", type=int, default=1, help="use every N-th frame")
    ap.add_argument("--max-frames", type=int, default=None, help="at most this many frames per sequence")
    ap.add_argument("--branching", type=int, default=10)
    ap.add_argument("--levels", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="output .npz (default: the package's data file)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.stride < 1:
        raise SlamError(f"--stride {args.stride}: must be >= 1")
    sets, used = extract_training_descriptors(args.sequences, args.features, args.stride, args.max_frames)
    params = {k: v for k, v in vars(args).items() if k != "out"}
    params["sequences"] = [Path(s).name for s in args.sequences]
    prov = provenance(params, {k: v["sequence_sha256"] for k, v in used.items()})
    prov["script"] = "python -m advslam.slam.vocabulary " + " ".join(sys.argv[1:] if argv is None else argv)
    prov["frames"] = {k: v["frames"] for k, v in used.items()}
    vocab = train_vocabulary(sets, args.features, args.branching, args.levels, seed=args.seed, provenance=prov)
    out = vocab.save(args.out or vocabulary_path(args.features))
    print(json.dumps({"features": args.features, "words": vocab.n_words, "out": str(out),
                      "bytes": out.stat().st_size}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
