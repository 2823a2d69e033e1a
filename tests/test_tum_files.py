"""Real TUM list files as TUM's tools and evo take them (issue 28): the official groundtruth files repeat
timestamps, and real files carry comments, CRLF endings and odd whitespace. Each accepted shape is evaluated
against evo's own result on the same file; what is truly broken is still one line naming file:line."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evo.tools import file_interface

from advslam.data.tum import read_groundtruth, read_pose_file
from advslam.errors import DataError, EvalError
from advslam.eval.metrics import evaluate

EVO_BIN = Path(sys.executable).parent
FR2_XYZ = "data/tum/groundtruth/rgbd_dataset_freiburg2_xyz-groundtruth.txt"
FR1_XYZ = "data/tum/groundtruth/rgbd_dataset_freiburg1_xyz-groundtruth.txt"


def _evo(tool: str, gt: Path, est: Path, tmp: Path, *args: str) -> dict:
    res = tmp / f"{tool}{'_'.join(args).replace('-', '')}.zip"
    subprocess.run([str(EVO_BIN / tool), "tum", str(gt), str(est), *args, "--save_results", str(res),
                    "--no_warnings"], check=True, capture_output=True)
    return file_interface.load_res_file(str(res)).stats


def _estimate(gt: Path, out: Path, seed: int = 0, step: int = 3) -> Path:
    """A noisy 30 Hz estimate of a groundtruth, written with every row of it (its repeats too)."""
    rng = np.random.default_rng(seed)
    _, ts, vals = read_pose_file(gt, repeats="all")
    ts, vals = ts[::step], vals[::step].copy()
    vals[:, :3] += np.cumsum(rng.normal(0, 0.002, (len(ts), 3)), axis=0)
    out.write_text("".join(f"{t:.6f} " + " ".join(f"{v:.6f}" for v in row) + "\n" for t, row in zip(ts, vals)))
    return out


def _assert_equals_evo(gt: Path, est: Path, tmp: Path) -> None:
    ours = evaluate(gt, est)
    assert ours["ate_rmse_se3_m"] == pytest.approx(_evo("evo_ape", gt, est, tmp, "-a")["rmse"], abs=1e-6)
    assert ours["ate_mean_origin_m"] == pytest.approx(_evo("evo_ape", gt, est, tmp, "--align_origin")["mean"],
                                                      abs=1e-6)


def test_the_official_fr2_xyz_groundtruth_with_its_repeated_stamp_evaluates_as_evo(shared, tmp_path, caplog):
    gt = shared(FR2_XYZ)
    lines = gt.read_text().splitlines()
    stamps = [ln.split()[0] for ln in lines if ln.strip() and not ln.startswith("#")]
    assert len(stamps) > len(set(stamps)), "the shared file is the official one, repeats and all"
    with caplog.at_level(logging.WARNING, logger="advslam.data.tum"):
        ts, _ = read_groundtruth(gt)
    assert np.all(np.diff(ts) > 0)  # one pose per stamp for interpolation
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and str(gt) in warned[0], warned
    assert "8 timestamp(s) repeat" in warned[0] and "first at line 4622" in warned[0]  # lines 4621-4622
    est = _estimate(gt, tmp_path / "est.txt")
    _assert_equals_evo(gt, est, tmp_path)
    _assert_equals_evo(gt, gt, tmp_path)  # its own repeats on both sides


def test_the_later_of_two_rows_wins_as_in_tums_associate(shared, tmp_path):
    src = shared(FR1_XYZ).read_text().splitlines()
    k = next(i for i, ln in enumerate(src) if not ln.startswith("#")) + 10
    moved = src[k].split()
    moved[1] = f"{float(moved[1]) + 0.001:.4f}"  # the second pose 1 mm off, as fr2_desk's lines 10862-10863
    gt = tmp_path / "gt.txt"
    gt.write_text("\n".join(src[:k + 1] + [" ".join(moved)] + src[k + 1:]) + "\n")
    ts, vals = read_groundtruth(gt)
    i = int(np.searchsorted(ts, float(moved[0])))
    assert ts[i] == float(moved[0]) and vals[i, 0] == float(moved[1])
    assert len(ts) == sum(not ln.startswith("#") for ln in src)
    lines, ts_all, _ = read_pose_file(gt, repeats="all")  # what evo is given: both rows, in file order
    assert len(ts_all) == len(ts) + 1 and ts_all[i] == ts_all[i + 1]


def test_real_files_shapes_are_accepted_and_equal_evo(shared, tmp_path):
    """The fr1_xyz groundtruth with a row repeated as fr2_desk's is, CRLF endings, a comment mid-file and no
    final newline: evo reads it as it is, and so do we, to the same metrics."""
    src = shared(FR1_XYZ).read_text().splitlines()
    body = [ln for ln in src if not ln.startswith("#")]
    rows = src[:3] + body[:200] + [body[199]] + ["# a comment mid-file"] + body[200:600]
    gt = tmp_path / "gt.txt"
    gt.write_bytes("\r\n".join(rows).encode())
    clean = tmp_path / "clean.txt"
    clean.write_text("\n".join(body[:600]) + "\n")
    est = _estimate(clean, tmp_path / "est.txt", seed=3)
    _assert_equals_evo(gt, est, tmp_path)
    # whitespace evo's csv reader refuses (two spaces, tabs, an indented comment, scientific notation): the
    # metrics of the clean file
    odd = tmp_path / "odd.txt"
    odd.write_text("\n".join(["   # indented comment"] + [
        ("  " + "\t".join(ln.split()) + "  ") if i % 2 else "{:.16e} ".format(float(ln.split()[0])) +
        " ".join(ln.split()[1:]) for i, ln in enumerate(body[:600])]))
    a, b = evaluate(odd, est), evaluate(clean, est)
    assert a["ate_rmse_se3_m"] == pytest.approx(b["ate_rmse_se3_m"], abs=1e-9)
    assert a["ate_mean_origin_m"] == pytest.approx(b["ate_mean_origin_m"], abs=1e-9)


@pytest.mark.parametrize("edit, message", [
    (lambda b: b[:5] + [b[5].replace(" ", " x", 1)] + b[6:], r"gt\.txt:\d+: non-numeric value"),
    (lambda b: b[:5] + [" ".join(b[5].split()[:6])] + b[6:], r"gt\.txt:\d+: expected a timestamp and 7 numbers"),
    (lambda b: b[:5] + [b[5].split()[0] + " nan" + " 0" * 6] + b[6:], r"gt\.txt:\d+: non-finite value"),
    (lambda b: b[:5] + [" ".join(b[5].split()[:4] + ["0", "0", "0", "0"])] + b[6:], r"gt\.txt:\d+: zero quaternion"),
    (lambda b: b[:5] + [b[7], b[6]] + b[8:], r"gt\.txt:\d+: unsorted timestamp .* goes back in time"),
    (lambda b: b[:1], r"gt\.txt: 1 pose\(s\); a trajectory needs at least two"),
])
def test_broken_files_are_still_refused_naming_the_line(shared, tmp_path, edit, message):
    body = [ln for ln in shared(FR1_XYZ).read_text().splitlines() if not ln.startswith("#")][:50]
    gt = tmp_path / "gt.txt"
    gt.write_text("\n".join(edit(body)) + "\n")
    with pytest.raises(DataError, match=message):
        read_pose_file(gt)
    with pytest.raises(EvalError, match=message):
        evaluate(gt, gt)
