"""The shared front-end cache (:mod:`advslam.slam.feature_cache`): a hit is bit-identical to a fresh
extraction, a run reads the same records and trajectory with it as without, only recorded (unperturbed) frames
are stored, and a damaged entry is recomputed, not trusted."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from advslam.data.tum import TumSequence
from advslam.slam.feature_cache import FeatureCache
from advslam.slam.features import make_extractor

TIMING = {"t_features", "t_matching", "t_pnp", "t_odometry", "t_ba", "t_total"}


def _same(a, b) -> None:
    for name in ("keypoints", "scores", "descriptors", "sigma"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
    assert a.pyramid == b.pyramid


@pytest.mark.parametrize("front_end", ["xfeat", "orb"])
def test_a_hit_is_bit_identical_to_a_fresh_extraction(front_end, xyz_head, tmp_path):
    rgb = next(iter(TumSequence(xyz_head, max_frames=1))).rgb
    extractor = make_extractor(front_end, top_k=500)
    cache = FeatureCache(extractor, root=tmp_path)
    fresh = extractor(rgb)
    first, second = cache(rgb), cache(rgb)
    assert (cache.misses, cache.hits) == (1, 1)
    _same(fresh, first)
    _same(fresh, second)
    other = FeatureCache(make_extractor(front_end, top_k=400), root=tmp_path)  # another option: another key
    assert other.dir != cache.dir and other(rgb).keypoints.shape[0] <= 400 and other.misses == 1


def test_a_damaged_entry_is_recomputed(xyz_head, tmp_path, caplog):
    rgb = next(iter(TumSequence(xyz_head, max_frames=1))).rgb
    cache = FeatureCache(make_extractor("orb", top_k=300), root=tmp_path)
    good = cache(rgb)
    cache.path(rgb).write_bytes(b"not an npz")
    again = cache(rgb)
    assert cache.misses == 2 and "unreadable feature cache entry" in caplog.text
    _same(good, again)


def _frames(out) -> list[dict]:
    with open(out / "frames.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def test_a_run_is_the_same_with_the_cache_cold_warm_and_off(xyz_head, tmp_path, monkeypatch):
    from advslam.attacks.config import AttackConfig
    from advslam.study.experiment import run_experiment

    monkeypatch.setenv("ADVSLAM_CACHE", str(tmp_path / "cache"))
    kw = dict(features="orb", max_frames=8, slam_overrides={"profile": "orbslam2"}, progress=False)
    runs = {}
    for name, switch in (("off", "0"), ("cold", "1"), ("warm", "1")):
        monkeypatch.setenv("ADVSLAM_FEATURE_CACHE", switch)
        runs[name] = run_experiment(xyz_head, AttackConfig(), tmp_path / name, force=True, **kw).out_dir
    stored = list((tmp_path / "cache" / "features").rglob("*.npz"))
    assert len(stored) == 8  # one entry a recorded frame, made by the cold run, read by the warm one
    for name in ("cold", "warm"):
        assert (runs[name] / "trajectory.txt").read_bytes() == (runs["off"] / "trajectory.txt").read_bytes()
        assert _frames(runs[name]) == _frames(runs["off"])
    # A rate-1/2 FGSM-free attack (noise) perturbs every other frame: those are never stored, the rest are read.
    monkeypatch.setenv("ADVSLAM_FEATURE_CACHE", "1")
    run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05, schedule="rate", rate="1/2"),
                   tmp_path / "rate", **kw)
    assert len(list((tmp_path / "cache" / "features").rglob("*.npz"))) == 8


def test_a_perturbed_frame_is_not_recorded(xyz_head):
    frame = next(iter(TumSequence(xyz_head, max_frames=1)))
    assert frame.recorded
    assert not frame.replace(rgb=np.ascontiguousarray(frame.rgb[::-1])).recorded
    assert frame.replace(depth=frame.depth * 1.01, rgb=frame.rgb).recorded  # a depth attack leaves RGB as recorded
