"""Shared fixtures. Tests needing the offline assets use ``shared``: they skip with a reason on a user's
machine and fail in CI (``ADVSLAM_REQUIRE_SHARED=1``) when the assets are missing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from advslam.core.paths import shared_dir

XYZ_HEAD = "data/tum/rgbd_dataset_freiburg1_xyz_head150"


def _shared_path(rel: str) -> Path:
    root = shared_dir()
    path = root / rel if root else None
    if path is None or not path.exists():
        msg = (f"offline asset {rel} not found under ADVSLAM_SHARED={os.environ.get('ADVSLAM_SHARED')!r}; "
               "point ADVSLAM_SHARED at the shared/ directory to run this test")
        if os.environ.get("ADVSLAM_REQUIRE_SHARED") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def shared():
    """A function ``rel -> Path`` into the shared offline assets."""
    return _shared_path


@pytest.fixture(scope="session")
def xyz_head() -> Path:
    """The first 150 real frames of TUM fr1_xyz."""
    return _shared_path(XYZ_HEAD)


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Keep test caches out of the user's ~/.cache unless CI set one."""
    if "ADVSLAM_CACHE" not in os.environ:
        os.environ["ADVSLAM_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield


@pytest.fixture(scope="session")
def model():
    """A small random-weight classifier (speed; the attacks' arithmetic does not care about the weights)."""
    from advslam.attacks.surrogates import load_surrogate

    return load_surrogate("random:mobilenetv2_050", seed=0)
