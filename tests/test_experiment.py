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
from advslam.study.experiment import AttackConfig, run_experiment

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
    assert again.cached and json.dumps(again.metrics, sort_keys=True) == json.dumps(res.metrics, sort_keys=True)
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
            assert 0 < float(r["ssim"]) < 1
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
        logged = [(int(float(r["work"])), r["keyframe"] in ("1", "True")) for r in csv.DictReader(fh)]
    replay = make_schedule("time", signal="work")
    for i in range(N):
        replay.decide(i, None)
        replay.observe(i, SimpleNamespace(work=logged[i][0], keyframe=logged[i][1], t_total=0.0))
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
    import advslam.slam.system as system

    real = system.Slam.process
    calls = {"n": 0}

    def crash(self, frame, extracted=None):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(self, frame, extracted)

    monkeypatch.setattr(system.Slam, "process", crash)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05), out, **FAST)
    assert not out.exists()
    monkeypatch.setattr(system.Slam, "process", real)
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


# ---- one owner per idea: the bank and the attacked run agree on every method's defaults ----------------

BANKED = [("fgsm", []), ("pgd", ["--steps", "2"]), ("mifgsm", ["--steps", "2"]), ("difgsm", ["--steps", "2"]),
          ("tifgsm", ["--steps", "2"]),
          ("pgd", ["--steps", "3", "--targeted", "--seed", "4", "--random-start"])]


@pytest.mark.parametrize("method,options", BANKED)
def test_bank_build_then_attack_computes_no_new_gradient(xyz_head, tmp_path, capsys, method, options):
    from advslam.cli import main

    common = ["--surrogate", "random:mobilenetv2_050", "--method", method, "--resolution", "resize",
              "--max-frames", "3", "--no-progress", *options]
    assert main(["bank", "build", str(xyz_head), "--eps", "0.05", "--device", "cpu", *common]) == 0
    built = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert built["gradients"] > 0
    assert main(["attack", str(xyz_head), "--eps", "0.05", "--features", "orb", "--out", str(tmp_path / "run"),
                 *common]) == 0
    run = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert run["n_attacked"] == 3 and run["gradients"] == 0


def test_options_a_method_or_schedule_would_ignore_are_rejected():
    with pytest.raises(ConfigError, match="rate='1/2' would be ignored"):
        AttackConfig(method="noise", eps=0.05, schedule="all", rate="1/2")
    with pytest.raises(ConfigError, match="steps would be ignored"):
        AttackConfig(method="fgsm", surrogate=SURROGATE, eps=0.05, steps=5)
    with pytest.raises(ConfigError, match="uses no surrogate"):
        AttackConfig(method="noise", surrogate=SURROGATE)
    with pytest.raises(ConfigError, match="seed=-1"):
        AttackConfig(method="noise", seed=-1)


@pytest.mark.parametrize("argv,match", [
    (["--max-frames", "-1"], "--max-frames"), (["--start", "-5"], "--start"),
    (["--method", "noise", "--rate", "1/2"], "rate='1/2' would be ignored"),
    (["--method", "noise", "--schedule", "rate"], "needs rate"),
])
def test_bad_attack_options_fail_before_any_output(xyz_head, tmp_path, capsys, argv, match):
    from advslam.cli import main

    base = ["attack", str(xyz_head), "--eps", "0.05", "--out", str(tmp_path / "run"), "--no-progress"]
    if "--method" not in argv:
        base += ["--method", "noise"]
    with pytest.raises(SystemExit) if argv[0] in ("--max-frames", "--start") else _no_raise():
        code = main(base + argv)
        assert code == 2
    assert match in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # no output, no partial directory


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_device_cuda_without_gpu_is_one_clear_error(xyz_head, tmp_path, capsys):
    import torch

    from advslam.cli import main

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: --device cuda is valid here")
    code = main(["attack", str(xyz_head), "--surrogate", "random:mobilenetv2_050", "--method", "fgsm",
                 "--eps", "0.05", "--device", "cuda", "--out", str(tmp_path / "run"), "--no-progress"])
    assert code == 2 and "cuda" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


# ---- nothing stale: the run key follows the frames' content and the models' content ----------------------

def _copy_head(xyz_head, dst, n):
    import shutil

    seq = TumSequence(xyz_head, max_frames=n)
    dst.mkdir()
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        shutil.copy(xyz_head / name, dst / name)
    for rgb, depth in seq.image_paths():
        for p in (rgb, depth):
            (dst / p.parent.name).mkdir(exist_ok=True)
            shutil.copy(p, dst / p.parent.name / p.name)
    return TumSequence(dst, max_frames=n)


def test_changed_frames_are_not_served_from_the_run_cache(xyz_head, tmp_path):
    seq = _copy_head(xyz_head, tmp_path / "rgbd_dataset_freiburg1_xyz_copy", 8)
    out = tmp_path / "run"
    first = run_experiment(seq.root, AttackConfig(), out, **{**FAST, "max_frames": 8})
    assert first.metrics["untracked_pct"] == 0.0
    for rgb, _ in seq.image_paths()[4:]:  # blacken the second half of the frames
        cv2.imwrite(str(rgb), np.zeros((480, 640, 3), np.uint8))
    again = run_experiment(seq.root, AttackConfig(), out, **{**FAST, "max_frames": 8})
    assert not again.cached and again.metrics["untracked_pct"] > 0


def test_a_replaced_model_file_is_a_different_run(tmp_path, xyz_head):
    from advslam.study.experiment import run_params
    from advslam.core.provenance import sha256_json

    model = tmp_path / "m.tflite"
    model.write_bytes(b"one")
    seq = TumSequence(xyz_head, max_frames=3)
    att = AttackConfig(method="fgsm", surrogate=f"tflite:{model}", eps=0.05)
    before = sha256_json(run_params(seq, att, "orb", None))
    model.write_bytes(b"two")
    assert sha256_json(run_params(seq, att, "orb", None)) != before


def test_random_frames_control_attacks_as_many_frames_as_the_time_schedule(xyz_head, tmp_path):
    timed = run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05, schedule="time"),
                           tmp_path / "time", **FAST)
    n = timed.run["summary"]["n_attacked"]
    assert 0 < n < N
    control = run_experiment(xyz_head, AttackConfig(method="noise", eps=0.05, schedule="random", count=n, seed=1),
                             tmp_path / "random", **FAST)
    assert control.run["summary"]["n_attacked"] == n
    assert control.run["attacked_frames"] != timed.run["attacked_frames"] or n == N - 2


def test_every_model_file_of_a_nested_spec_is_in_the_run_key(tmp_path):
    from advslam.core.runkey import spec_sha256

    a, b = tmp_path / "a.tflite", tmp_path / "b.tflite"
    a.write_bytes(b"a")
    b.write_bytes(b"b")
    spec = f"ensemble:tflite:{a}+tflite:{b}"
    before = spec_sha256(spec)
    a.write_bytes(b"A")
    assert spec_sha256(spec) != before
    before = spec_sha256(f"midlayer:tflite:{b}@ops.3")
    b.write_bytes(b"B")
    assert spec_sha256(f"midlayer:tflite:{b}@ops.3") != before


def test_the_front_end_a_frame_ahead_gives_the_same_run_and_a_reacting_schedule_refuses_it(xyz_head, tmp_path):
    """An attacked run with its front end a frame ahead (the default where the schedule allows it) has the
    serial run's records and trajectory bit for bit; the time schedule, which reacts to each record, refuses it."""
    import pandas as pd

    attack = AttackConfig(method="noise", eps=0.1, channels="shared", seed=2)
    runs = {p: run_experiment(xyz_head, attack, tmp_path / str(p), force=True, prefetch=p, **FAST).out_dir
            for p in (True, False)}
    frames = {p: pd.read_csv(d / "frames.csv").filter(regex="^(?!t_)") for p, d in runs.items()}  # not timings
    pd.testing.assert_frame_equal(frames[True], frames[False])
    assert (runs[True] / "trajectory.txt").read_bytes() == (runs[False] / "trajectory.txt").read_bytes()
    assert "t_attack_s" in pd.read_csv(runs[True] / "attack.csv")
    assert json.loads((runs[True] / "run.json").read_text())["provenance"]["device"] is None  # noise: no surrogate
    with pytest.raises(ConfigError, match="reacts to each frame's record"):
        run_experiment(xyz_head, AttackConfig(method="noise", eps=0.1, schedule="time"), tmp_path / "time",
                       prefetch=True, **FAST)
    assert not (tmp_path / "time").exists()


def test_device_auto_runs_where_a_gpu_is_or_on_the_cpu_and_is_recorded(xyz_head, tmp_path):
    import torch

    res = run_experiment(xyz_head, AttackConfig(method="fgsm", surrogate=SURROGATE, eps=0.05), tmp_path / "run",
                         device="auto", **{**FAST, "max_frames": 3})
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert json.loads((res.out_dir / "run.json").read_text())["provenance"]["device"] == expected
