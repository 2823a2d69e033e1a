"""advslam's metrics equal evo_ape / evo_rpe on the same files (to 1e-6 m)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evo.tools import file_interface

from advslam.cli import main as cli_main
from advslam.data.tum import pose_matrix, read_groundtruth
from advslam.errors import EvalError
from advslam.eval.metrics import KEYS, evaluate, rpe_delta_frames, write_tum

EVO_BIN = Path(sys.executable).parent


def _evo(tool: str, gt: Path, est: Path, tmp: Path, *args: str) -> dict:
    res = tmp / f"{tool}{'_'.join(args).replace('-', '')}.zip"
    subprocess.run([str(EVO_BIN / tool), "tum", str(gt), str(est), *args, "--save_results", str(res),
                    "--no_warnings"], check=True, capture_output=True)
    return file_interface.load_res_file(str(res)).stats


def _perturbed_copy(gt: Path, out: Path, seed: int, step: int = 3, hold: slice | None = None) -> None:
    """A 30 Hz estimate from a 100 Hz groundtruth: noisy, drifting, rotated into another world frame."""
    rng = np.random.default_rng(seed)
    ts, vals = read_groundtruth(gt)
    ts, vals = ts[::step], vals[::step]
    world = pose_matrix(np.array([0.3, -1.0, 0.5, *np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9])]))
    drift = np.cumsum(rng.normal(0, 0.002, (len(ts), 3)), axis=0)
    poses = []
    for k, v in enumerate(vals):
        T = pose_matrix(v)
        T[:3, 3] += drift[k] + rng.normal(0, 0.005, 3)
        poses.append(world @ T)
    if hold is not None:  # untracked frames hold the last tracked pose
        for k in range(hold.start, hold.stop):
            poses[k] = poses[hold.start - 1]
    write_tum(out, ts, poses)


@pytest.mark.parametrize("name", ["xyz", "desk"])
def test_matches_evo_on_real_groundtruth(shared, tmp_path, name):
    gt = shared(f"data/tum/groundtruth/rgbd_dataset_freiburg1_{name}-groundtruth.txt")
    est = tmp_path / "est.txt"
    _perturbed_copy(gt, est, seed=1, hold=slice(100, 130))
    ours = evaluate(gt, est)
    assert ours["ate_rmse_se3_m"] == pytest.approx(_evo("evo_ape", gt, est, tmp_path, "-a")["rmse"], abs=1e-6)
    assert ours["ate_mean_origin_m"] == pytest.approx(
        _evo("evo_ape", gt, est, tmp_path, "--align_origin")["mean"], abs=1e-6)
    delta = ours["rpe_delta_frames"]
    assert delta == 33  # 1 s at the 33 Hz of this every-third-sample estimate of a 100 Hz groundtruth
    rpe = _evo("evo_rpe", gt, est, tmp_path, "--delta", str(delta), "--delta_unit", "f")["rmse"]
    assert ours["rpe_trans_rmse_m"] == pytest.approx(rpe, abs=1e-6)
    # The world-frame rotation is removed by alignment: errors are of the noise's size, not metres.
    assert 0.003 < ours["ate_rmse_se3_m"] < 0.2


def test_identity_estimate_scores_zero(shared, tmp_path):
    gt = shared("data/tum/groundtruth/rgbd_dataset_freiburg1_xyz-groundtruth.txt")
    m = evaluate(gt, gt)
    assert m["ate_rmse_se3_m"] < 1e-9 and m["ate_mean_origin_m"] < 1e-9 and m["untracked_pct"] == 0.0


def test_untracked_from_frames_csv(shared, tmp_path):
    gt = shared("data/tum/groundtruth/rgbd_dataset_freiburg1_xyz-groundtruth.txt")
    est = tmp_path / "trajectory.txt"
    _perturbed_copy(gt, est, seed=2)
    n = sum(1 for ln in est.read_text().splitlines() if ln and not ln.startswith("#"))
    states = ["TRACKED"] * n
    states[10:30] = ["LOST"] * 20
    (tmp_path / "frames.csv").write_text("index,state\n" + "".join(f"{i},{s}\n" for i, s in enumerate(states)))
    assert evaluate(gt, est)["untracked_pct"] == pytest.approx(100 * 20 / n)


def test_cli_json_keys(shared, tmp_path, capsys):
    gt = shared("data/tum/groundtruth/rgbd_dataset_freiburg1_xyz-groundtruth.txt")
    est = tmp_path / "est.txt"
    _perturbed_copy(gt, est, seed=3)
    assert cli_main(["evaluate", "--gt", str(gt), "--est", str(est), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(out) == list(KEYS)
    assert out["ate_rmse_se3_m"] == pytest.approx(evaluate(gt, est)["ate_rmse_se3_m"])


def test_rpe_delta_frames():
    assert rpe_delta_frames(np.arange(0, 5, 1 / 30)) == 30
    assert rpe_delta_frames(np.array([0.0])) == 1


def test_bad_trajectory_files(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 2.0 3.0\n")
    with pytest.raises(EvalError, match="not a TUM trajectory"):
        evaluate(bad, bad)
    with pytest.raises(EvalError, match="trajectory file not found"):
        evaluate(tmp_path / "nope.txt", bad)
    assert cli_main(["evaluate", "--gt", str(tmp_path / "nope.txt"), "--est", str(bad)]) == 2
    assert "trajectory file not found" in capsys.readouterr().err
