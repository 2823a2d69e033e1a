"""Universal perturbations (:mod:`advslam.attacks.universal`) and the black-box study (:mod:`advslam.study.blackbox`):
the learned delta stays within eps and raises the surrogate's loss on its training frames, a stored delta reads back
verified (a damaged one is refused), the ``universal`` method adds the same delta to every frame and refuses a
budget or frame size it was not learned for, its run is keyed by the delta's content, and the study names a bad
source and refuses to judge a delta on the frames it was learned on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from advslam.attacks import universal
from advslam.attacks.config import AttackConfig
from advslam.data.tum import TumSequence
from advslam.errors import AdvslamError, AttackError, ConfigError


@pytest.fixture(scope="module")
def frames(xyz_head) -> list[np.ndarray]:
    seq = TumSequence(xyz_head, max_frames=40)
    return [seq[i].rgb for i in (0, 20, 39)]


@pytest.fixture(scope="module")
def surrogate():
    from advslam.attacks.surrogates import load_surrogate

    return load_surrogate("feature:xfeat:match")


@pytest.fixture(scope="module")
def learned(frames, surrogate):
    return universal.learn(frames[:2], surrogate, 0.03, steps=4, batch=2, seed=3)


def _mean_loss(sur, imgs, delta) -> float:
    from advslam.attacks.base import to_tensor

    d = torch.from_numpy(delta).permute(2, 0, 1)
    with torch.no_grad():
        return float(np.mean([float(sur.loss((to_tensor(im) + d).clamp(0, 1), sur.prepare(to_tensor(im))))
                              for im in imgs]))


def test_learned_delta_is_in_the_ball_and_raises_the_loss(frames, surrogate, learned):
    assert learned.delta.shape == frames[0].shape and learned.delta.dtype == np.float32
    assert float(np.abs(learned.delta).max()) <= 0.03 + 1e-7
    # against random signs of the same budget (what the ascent starts near): the steps climbed
    rng = np.random.default_rng(0)
    signs = rng.choice([-0.03, 0.03], size=frames[0].shape).astype(np.float32)
    assert _mean_loss(surrogate, frames[:2], learned.delta) > _mean_loss(surrogate, frames[:2], signs)
    assert learned.meta["steps"] == 4 and learned.meta["surrogate"] == "feature:xfeat:match"
    again = universal.learn(frames[:2], surrogate, 0.03, steps=4, batch=2, seed=3)
    assert np.array_equal(again.delta, learned.delta)  # seeded: the same delta


def test_learn_names_bad_input(frames, surrogate):
    with pytest.raises(AttackError, match="no|none"):
        universal.learn([], surrogate, 0.03)
    with pytest.raises(AttackError, match="differ in size"):
        universal.learn([frames[0], frames[0][:100]], surrogate, 0.03)
    with pytest.raises(AttackError, match="batch"):
        universal.learn(frames, surrogate, 0.03, batch=0)


def test_saved_delta_reads_back_verified(tmp_path, learned):
    path = universal.save(learned, tmp_path / "u.npz", train_sequence="fr1_xyz")
    back = universal.load(path)
    assert np.abs(back.delta - learned.delta).max() <= universal.STORAGE_TOL
    assert back.eps == 0.03 and back.meta["train_sequence"] == "fr1_xyz"
    assert not list(tmp_path.glob("*.partial"))
    bad = tmp_path / "damaged.npz"
    with np.load(path) as z:
        parts = dict(z)
    parts["delta"] = parts["delta"].copy()
    parts["delta"][0, 0, 0] = 0
    np.savez(bad, **parts)
    with pytest.raises(AttackError, match="sha256"):
        universal.load(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a file")
    with pytest.raises(AttackError, match="junk.npz"):
        universal.load(tmp_path / "junk.npz")
    with pytest.raises(AttackError, match="not found"):
        universal.load(tmp_path / "missing.npz")


def test_universal_method_adds_the_same_delta_to_every_frame(tmp_path, frames, learned):
    from advslam.attacks.perturber import Perturber
    from advslam.data.tum import Frame

    path = universal.save(learned, tmp_path / "u.npz")
    p = Perturber(AttackConfig(method="universal", perturbation=str(path), eps=0.03))
    deltas = [p.delta(im, i) for i, im in enumerate(frames)]
    assert all(np.array_equal(deltas[0], d) for d in deltas[1:])
    assert np.abs(deltas[0] - learned.delta).max() <= universal.STORAGE_TOL
    assert p.gradients == 0  # nothing is computed at attack time
    frame = Frame(index=0, timestamp=0.0, rgb=frames[0], depth=np.ones(frames[0].shape[:2], np.float32), pose=None)
    adv, stats = p(frame, None)
    assert stats["linf"] <= 0.03 + 0.5 / 255 + 1e-9
    with pytest.raises(AttackError, match="larger than the run's eps"):
        Perturber(AttackConfig(method="universal", perturbation=str(path), eps=0.01)).delta(frames[0], 0)
    with pytest.raises(AttackError, match="shape"):
        Perturber(AttackConfig(method="universal", perturbation=str(path), eps=0.03)).delta(frames[0][:240], 0)


def test_universal_config_and_run_key(tmp_path, frames, learned, xyz_head):
    from advslam.study.experiment import run_params

    with pytest.raises(ConfigError, match="perturbation=PATH"):
        AttackConfig(method="universal", eps=0.03)
    with pytest.raises(ConfigError, match="block"):
        AttackConfig(method="universal", perturbation="x.npz", eps=0.03, block=2)
    a = universal.save(learned, tmp_path / "a.npz")
    b = universal.save(universal.Universal(-learned.delta, 0.03, learned.meta), tmp_path / "b.npz")
    seq = TumSequence(xyz_head, max_frames=3)
    ka = run_params(seq, AttackConfig(method="universal", perturbation=str(a), eps=0.03), "orb", None)
    kb = run_params(seq, AttackConfig(method="universal", perturbation=str(b), eps=0.03), "orb", None)
    assert ka["perturbation_sha256"] != kb["perturbation_sha256"]
    assert "perturbation_sha256" not in run_params(seq, AttackConfig(), "orb", None)


def test_blackbox_names_bad_sources_and_refuses_its_training_frames(xyz_head, tmp_path):
    import os
    import shutil

    from advslam.study import blackbox

    twin = tmp_path / "rgbd_dataset_freiburg1_twin"  # the same images under another directory (a head and its full sequence)
    twin.mkdir()
    for entry in Path(xyz_head).iterdir():
        (os.symlink(entry, twin / entry.name) if entry.is_dir() else shutil.copy(entry, twin / entry.name))
    with pytest.raises(ConfigError, match="learned on"):
        blackbox.compare_universal(twin, xyz_head, seeds=[0], frames=3, start=14, train_frames=2, train_stride=14)
    assert blackbox.is_white_box("aliked+disk", "aliked") and not blackbox.is_white_box("aliked+disk", "xfeat")

    assert blackbox.source_spec("aliked") == "feature:aliked:match"
    assert blackbox.source_spec("aliked+disk") == "ensemble:feature:aliked:match+feature:disk:match"
    with pytest.raises(ConfigError, match="orb"):
        blackbox.source_spec("orb")
    with pytest.raises(ConfigError, match="same sequence"):
        blackbox.compare_universal(xyz_head, xyz_head, seeds=[0], frames=3)
    with pytest.raises(ConfigError, match="front end"):
        blackbox.compare_transfer(xyz_head, targets=["sift"], seeds=[0], frames=3)
    with pytest.raises(ConfigError, match="stride"):
        blackbox.training_frames(xyz_head, 2, 0)
    with pytest.raises(ConfigError, match="only"):
        blackbox.training_frames(xyz_head, 100, 7)
    assert issubclass(ConfigError, AdvslamError)


def test_summarize_pairs_each_target_with_its_own_control():
    from advslam.study import blackbox

    rows = []
    for target, wb in (("xfeat", 10.0), ("orb", 200.0)):
        for s in range(5):
            for name, kind, source, inl in ((blackbox.CLEAN, "clean", "", 300.0),
                                            (blackbox.CONTROL, "control", "", 250.0 + s),
                                            (blackbox.FIXED_NOISE, "control", "", 240.0 - s),
                                            ("pgd xfeat", "white box" if target == "xfeat" else "transfer", "xfeat",
                                             wb + s)):
                rows.append({"target": target, "attack": name, "kind": kind, "source": source, "method": "pgd",
                             "surrogate": "x", "seed": s, "median_inliers": inl, "lost_pct": 0.0, "ate_rmse": 0.01})
    import pandas as pd

    summary = blackbox.summarize(pd.DataFrame(rows))
    wb = summary[(summary["target"] == "xfeat") & (summary["attack"] == "pgd xfeat")].iloc[0]
    tr = summary[(summary["target"] == "orb") & (summary["attack"] == "pgd xfeat")].iloc[0]
    assert wb["verdict"] == "smaller" and wb["kind"] == "white box" and wb["ratio_mean"] < 0.1
    assert tr["verdict"] == "smaller" and 0.7 < tr["ratio_mean"] < 0.85  # against orb's control, not xfeat's
    assert tr["verdict_fixed"] == "smaller" and tr["mde_fixed_inliers"] > 0  # and against the fixed pattern
    m = blackbox.matrix(summary, "ratio_mean")
    assert list(m.index) == ["xfeat"] and set(m.columns) == {"xfeat", "orb"}
    best = blackbox.best_blackbox(summary, "orb")
    assert best["attack"] == "pgd xfeat"
    assert blackbox.best_blackbox(summary, "xfeat") is None  # the white box is no black box
    lines = blackbox.sentences(summary, "here")
    assert any("black box" in x and "orb" in x for x in lines) and any("(white box)" in x for x in lines)
