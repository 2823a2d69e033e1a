"""The front end's features of a recorded frame, computed once and shared by every run that sees it unchanged.

A cell of the study runs the same frames many times: the clean run, the unattacked frames of a Rate or
Spatially-Adaptive schedule, the clean runs of other notebooks on the same frames, an attack on the depth
channel (RGB untouched). The front end is the largest per-frame cost of a clean frame, and its output depends
on the image alone, so :class:`FeatureCache` keys it by the image's bytes and by everything else the bits
depend on: the front end and its options, its torch thread count (a convolution's reduction order follows it),
the CPU's numerics (:func:`advslam.core.provenance.numerics_fingerprint`) and the result code's version
(:func:`advslam.core.runkey.code_version`). A hit returns exactly the bits a fresh
extraction gives (``tests/test_feature_cache.py``), so a run's records and trajectory do not depend on the cache.

Only *recorded* frames (``Frame.recorded``: the image as decoded from its file) are stored: a perturbed image is
rarely seen twice, and caching every one would fill the disk. Entries are written to a temporary file and renamed
into place, so an interrupted run leaves none half-written. ``ADVSLAM_FEATURE_CACHE=0`` turns the cache off.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
import zipfile
from pathlib import Path

import numpy as np

from advslam.slam.features import FeatureExtractor, Features

logger = logging.getLogger(__name__)

#: Environment switch: ``0`` computes every frame's features afresh.
ENV = "ADVSLAM_FEATURE_CACHE"


def enabled() -> bool:
    """Whether runs share recorded frames' features (``ADVSLAM_FEATURE_CACHE`` is not ``0``)."""
    return os.environ.get(ENV, "1") != "0"


def _extractor_key(extractor: FeatureExtractor) -> str:
    from advslam.core.provenance import sha256_json
    from advslam.core.runkey import code_version

    threads = None
    if extractor.name != "orb":  # the torch front ends: their bits follow the thread count
        import torch

        threads = torch.get_num_threads()
    from advslam.core.provenance import numerics_fingerprint

    # the CPU's numerics too: another CPU's kernels round differently, so a shared $ADVSLAM_CACHE serves a machine
    # only the bits it would compute itself
    return sha256_json({"front_end": extractor.name, "top_k": extractor.top_k, "threshold": extractor.threshold,
                        "torch_threads": threads, "code_version": code_version(),
                        "numerics": numerics_fingerprint()})[:16]


class FeatureCache:
    """``cache(rgb) -> Features``: ``extractor(rgb)``, read back when this image was extracted before."""

    def __init__(self, extractor: FeatureExtractor, root: str | Path | None = None):
        from advslam.core.paths import cache_dir

        self.extractor = extractor
        self.root = Path(root) if root is not None else cache_dir() / "features"
        self.dir = self.root / f"{extractor.name}-{_extractor_key(extractor)}"
        self.hits = self.misses = 0

    def path(self, rgb: np.ndarray) -> Path:
        from advslam.core.provenance import frame_sha256

        digest = frame_sha256(rgb)
        return self.dir / digest[:2] / f"{digest}.npz"

    def __call__(self, rgb: np.ndarray) -> Features:
        return self.extract(rgb)[0]

    def extract(self, rgb: np.ndarray) -> tuple[Features, float]:
        """``(features, seconds)``: the seconds the extraction took when it was computed, so a frame's
        ``t_features`` (and the stage timelines summed from it) do not depend on whether the cache was warm."""
        path = self.path(rgb)
        hit = self._read(path)
        if hit is not None:
            self.hits += 1
            return hit
        self.misses += 1
        t = time.perf_counter()
        feats = self.extractor(rgb)
        seconds = time.perf_counter() - t
        self._write(path, feats, seconds)
        return feats, seconds

    @staticmethod
    def _read(path: Path) -> tuple[Features, float] | None:
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                sigma = z["sigma"] if "sigma" in z else None
                pyramid = (float(z["pyramid"][0]), int(z["pyramid"][1])) if "pyramid" in z else None
                return (Features(z["keypoints"], z["scores"], z["descriptors"], sigma, pyramid),
                        float(z["seconds"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # unreadable: recompute
            logger.warning("%s: unreadable feature cache entry (%s); extracting afresh", path, exc)
            return None

    @staticmethod
    def _write(path: Path, feats: Features, seconds: float) -> None:
        arrays = {"keypoints": feats.keypoints, "scores": feats.scores, "descriptors": feats.descriptors,
                  "seconds": np.float64(seconds)}
        if feats.sigma is not None:
            arrays["sigma"] = feats.sigma
        if feats.pyramid is not None:
            arrays["pyramid"] = np.array(feats.pyramid, dtype=np.float64)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex}.npz")
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)
        except OSError as exc:  # a cache that cannot be written costs time, never the run
            logger.warning("%s: cannot write the feature cache (%s); the run goes on without it", path, exc)
