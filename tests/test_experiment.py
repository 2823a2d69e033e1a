"""The attacked run: schedules decide exactly, masks hold, caches are reused, interruptions leave nothing."""

from __future__ import annotations

import csv
import json
import os
import stat

import cv2
import numpy as np
import pytest

from advslam.data import TumSequence
from advslam.errors import ConfigError
from advslam.experiment import AttackConfig, run_experiment

N = 12
FAST = {"features": "orb", "max_frames": N, "progress": False}
SURROGATE = "random:mobilenetv2_100"


def _attack_rows(out):
    with open(out / "attack.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_baseline_writes_all_outputs_and_is_reused(xyz_head, tmp_path):
    out = tmp_path / "base"
    res = run_experiment(xyz_head, AttackConfig(), out, **FAST)
    assert not res.cached
    for f in ("trajectory.txt", "frames.csv", "metrics.json", "attack.csv", "run.json"):
        assert (out / f).is_file()
    assert res.metrics["n_frames"] == N and res.run["summary"]["n_attacked"] == 0
    # Written atomically through temp files, yet with ordinary permissions (not mkdtemp's 0700).
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask
    assert stat.S_IMODE((out / "run.json").stat().st_mode) == 0o666 & ~mask
    again = run_experiment(xyz_head, AttackConfig(), out, **FAST)
    assert again.cached and again.metrics == res.metrics
    # Different parameters are a different run, not a cache hit.
    other = run_experiment(xyz_head, AttackConfig(), out, **{**FAST, "max_frames": N - 2})
    assert not other.cached and other.metrics["n_frames"] == N - 2


def test_rate_schedule_attacks_exactly_every_third_frame(xyz_head, tmp_path):
    att = AttackConfig(method="noise", eps=0.05, schedule="rate", rate="1/3", phase=1)
    res = run_experiment(xyz_head, att, tmp_path / "rate", **FAST)
    expected = [i for i in range(N) if (i - 1) % 3 == 0]
    assert res.run["attacked_frames"] == expected
    rows = _attack_rows(res.out_dir)
    assert [int(r["index"]) for r in rows if r["attacked"] == "1"] == expected
    for r in rows:
        if r["attacked"] == "1":
            assert float(r["linf"]) <= 0.05 + 0.5 / 255 + 1e-9 and float(r["frac_pixels"]) == 1.0
    assert res.run["summary"]["attacked_frac"] == pytest.approx(len(expected) / N)


def test_time_schedule_is_reproducible_with_work_signal(xyz_head, tmp_path):
    att = AttackConfig(method="noise", eps=0.05, schedule="time", signal="work")
    a = run_experiment(xyz_head, att, tmp_path / "t1", **FAST)
    b = run_experiment(xyz_head, att, tmp_path / "t2", **FAST)
    assert a.run["attacked_frames"] == b.run["attacked_frames"]
    assert 0 not in a.run["attacked_frames"]
    # Replaying the logged work counts through a fresh schedule gives the same decisions: the run's
    # schedule saw exactly what SLAM logged, in order.
    from types import SimpleNamespace

    from advslam.attacks.schedules import make_schedule

    with open(a.out_dir / "frames.csv", newline="") as fh:
        work = [int(float(r["work"])) for r in csv.DictReader(fh)]
    replay = make_schedule("time", signal="work")
    for i in range(N):
        replay.decide(i, None)
        replay.observe(i, SimpleNamespace(work=work[i], t_total=0.0))
    assert list(replay.attacked) == a.run["attacked_frames"]
    assert 0 < len(replay.attacked) < N


def test_fgsm_rerun_takes_every_perturbation_from_the_bank(xyz_head, tmp_path, monkeypatch):
    monkeypatch.setenv("ADVSLAM_CACHE", str(tmp_path / "cache"))  # a cold bank, whatever earlier runs left
    att = AttackConfig(method="fgsm", surrogate=SURROGATE, eps=0.05, resolution="resize")
    first = run_experiment(xyz_head, att, tmp_path / "f", **{**FAST, "max_frames": 4})
    assert first.run["summary"]["gradients"] == 4
    again = run_experiment(xyz_head, att, tmp_path / "f", force=True, **{**FAST, "max_frames": 4})
    assert again.run["summary"]["gradients"] == 0
    # A different budget derives from the same stored gradient signs.
    other = run_experiment(xyz_head, AttackConfig(method="fgsm", surrogate=SURROGATE, eps=0.15,
                                                  resolution="resize"), tmp_path / "f15", **{**FAST, "max_frames": 4})
    assert other.run["summary"]["gradients"] == 0


def test_spatial_attack_leaves_pixels_outside_boxes_untouched(shared, xyz_head, tmp_path):
    cfg = shared("models/detect/yolo-fastest-1.1-xl.cfg")
    weights = shared("models/detect/yolo-fastest-1.1-xl.weights")
    att = AttackConfig(method="noise", eps=0.1, schedule="spatial", detector=f"darknet:{cfg}:{weights}")
    res = run_experiment(xyz_head, att, tmp_path / "sp", save_frames=True, **{**FAST, "max_frames": 6})
    assert res.run["attacked_frames"], "yolo-fastest found no object on the first frames of fr1_xyz"
    seq = TumSequence(xyz_head, max_frames=6)
    rows = _attack_rows(res.out_dir)
    for i in res.run["attacked_frames"]:
        clean = seq[i].rgb
        adv = cv2.imread(str(res.out_dir / "frames" / "rgb" / f"{seq[i].timestamp:.6f}.png"))[:, :, ::-1]
        changed = np.any(adv != clean, axis=2)
        frac = float(rows[i]["frac_pixels"])
        assert 0 < frac < 1
        # Changed pixels all lie inside the boxes: their count cannot exceed the boxes' area.
        assert changed.mean() <= frac + 1e-12
        assert changed.mean() > 0.5 * frac  # noise of 0.1 changes nearly every pixel it touches


def test_interrupted_run_leaves_no_outputs(xyz_head, tmp_path, monkeypatch):
    import advslam.slam.pipeline as pipeline

    real = pipeline.Slam.process
    calls = {"n": 0}

    def crash(self, frame):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(pipeline.Slam, "process", crash)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05), out, **FAST)
    assert not out.exists()
    monkeypatch.setattr(pipeline.Slam, "process", real)
    res = run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05), out, **FAST)
    assert not res.cached and json.loads((out / "run.json").read_text())["label"] == res.run["label"]


def test_bad_configs():
    with pytest.raises(ConfigError, match="unknown attack method 'fgm'"):
        AttackConfig(method="fgm")
    with pytest.raises(ConfigError, match="needs a surrogate"):
        AttackConfig(method="fgsm")
    with pytest.raises(ConfigError, match="spatial schedule needs a detector"):
        AttackConfig(method="noise", schedule="spatial")
    with pytest.raises(Exception, match="eps=1.5 is outside"):
        AttackConfig(method="noise", eps=1.5)
