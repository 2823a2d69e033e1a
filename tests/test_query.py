"""The query attack (:mod:`advslam.attacks.query`) and the probe it queries (:meth:`advslam.slam.system.Slam.probe`):
the search keeps the eps-ball and its budget, never worsens its score and stops at the first LOST candidate; a
probe leaves the live SLAM exactly as it was; an attacked run reads no gradient (autograd made to fail) and records
its probes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from advslam.attacks.config import AttackConfig
from advslam.attacks.query import SquareAttack, score
from advslam.data.tum import TumSequence
from advslam.errors import AttackError, ConfigError


def _grey_probe(rgb0: np.ndarray, lost_below: float | None = None):
    """A stand-in SLAM: 'tracks' fewer points the more the grey image changed; LOST past a threshold."""
    calls = []

    def probe(rgb: np.ndarray):
        calls.append(rgb)
        change = float(np.abs(rgb.astype(float).mean(-1) - rgb0.astype(float).mean(-1)).mean())
        tracked = int(1000 - 100 * change)
        return ("LOST", 0) if lost_below is not None and tracked < lost_below else ("TRACKED", tracked)

    return probe, calls


def test_square_attack_keeps_its_ball_and_budget_and_never_worsens():
    rgb = np.full((48, 64, 3), 128, np.uint8)
    probe, calls = _grey_probe(rgb)
    atk = SquareAttack(0.05, queries=15)
    delta = atk(rgb, 0, probe)
    assert delta.shape == rgb.shape and float(np.abs(delta).max()) <= 0.05 + 1e-7
    assert len(calls) == atk.last["queries_used"] <= 15
    scores = [score(*probe(c)) for c in calls[:15]]
    assert atk.last["best_score"] <= scores[0]  # the stripes' start, never worse
    assert np.array_equal(SquareAttack(0.05, queries=15)(rgb, 0, _grey_probe(rgb)[0]), delta)  # seeded


def test_square_attack_stops_at_the_first_lost_candidate():
    rgb = np.full((48, 64, 3), 128, np.uint8)
    probe, calls = _grey_probe(rgb, lost_below=2000)  # every candidate is LOST
    atk = SquareAttack(0.05, queries=50)
    atk(rgb, 3, probe)
    assert len(calls) == 1 and atk.last["lost"]


def test_bad_query_settings_are_named():
    with pytest.raises(AttackError, match="queries=0"):
        SquareAttack(0.05, queries=0)
    with pytest.raises(ConfigError, match="modality"):
        AttackConfig(method="square", eps=0.05, modality="depth")
    with pytest.raises(ConfigError, match="defense"):
        from advslam.attacks.perturber import Perturber

        Perturber(AttackConfig(method="square", eps=0.05), defense="jpeg:75")


def test_a_probe_leaves_the_live_slam_as_it_was(xyz_head):
    from advslam.attacks.apply import apply_perturbation
    from advslam.slam.config import SlamConfig
    from advslam.slam.system import Slam

    seq = TumSequence(xyz_head, max_frames=8)
    frames = list(seq)
    cfg = SlamConfig(features="orb", profile="orbslam2")
    plain, probed = Slam(seq.camera, cfg), Slam(seq.camera, cfg)
    rng = np.random.default_rng(0)
    seen = []
    for f in frames:
        noisy = apply_perturbation(f.rgb, rng.choice([-0.1, 0.1], size=f.rgb.shape).astype(np.float32))
        seen.append(probed.probe(f.replace(rgb=noisy)))
        predicted = probed.probe(f)  # the frame itself: what the SLAM will publish for it (a due BA landed first)
        a, b = plain.process(f), probed.process(f)
        assert (a.state, a.n_inliers, a.reason) == (b.state, b.n_inliers, b.reason)
        assert predicted == (b.state, b.n_inliers)
        if a.pose is not None:
            assert np.array_equal(a.pose, b.pose)
    assert all(isinstance(n, int) for _, n in seen) and any(n > 0 for _, n in seen[1:])
    with pytest.raises(Exception, match="odometry"):
        Slam(seq.camera, SlamConfig(features="orb", profile="full")).probe(frames[0])


def test_an_attacked_run_reads_no_gradient(xyz_head, tmp_path, monkeypatch):
    from advslam.study.experiment import run_experiment

    def refuse(*args, **kwargs):
        raise AssertionError("the query attack took a gradient")

    monkeypatch.setattr(torch.autograd, "grad", refuse)
    monkeypatch.setattr(torch.Tensor, "backward", refuse)
    res = run_experiment(xyz_head, AttackConfig(method="square", eps=0.05, queries=3), tmp_path / "run",
                         features="orb", max_frames=5, slam_overrides={"profile": "orbslam2"}, progress=False)
    s = res.run["summary"]
    assert s["gradients"] == 0 and 5 <= s["queries"] <= 15 and s["n_attacked"] == 5
    assert res.run["params"]["attack"]["queries"] == 3
