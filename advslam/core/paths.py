"""Where advslam finds the shared offline assets and keeps its caches."""

from __future__ import annotations

import os
from pathlib import Path

#: Environment variable naming the directory with offline data and models (tests, CI).
SHARED_ENV = "ADVSLAM_SHARED"
#: The checkout (or installed tree) the package lives in: ``notebooks/``, ``params/`` and ``reports/`` sit here.
CHECKOUT = Path(__file__).resolve().parents[2]
#: The package's own notebooks, which a parameter file names by stem.
NOTEBOOKS = CHECKOUT / "notebooks"

#: Environment variable overriding the cache directory (perturbation bank, detections).
CACHE_ENV = "ADVSLAM_CACHE"


def shared_dir() -> Path | None:
    """The offline asset directory, if one is configured or sits beside the checkout."""
    env = os.environ.get(SHARED_ENV)
    if env:
        return Path(env).expanduser().resolve()
    guess = CHECKOUT.parent / "shared"
    return guess if guess.is_dir() else None


def cache_dir() -> Path:
    """The cache root (``~/.cache/advslam`` unless ``ADVSLAM_CACHE`` says otherwise)."""
    env = os.environ.get(CACHE_ENV)
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "advslam"
    root.mkdir(parents=True, exist_ok=True)
    return root
