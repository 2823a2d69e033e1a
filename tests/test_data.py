"""TUM reader: the real fr1_xyz head, association, groundtruth interpolation and every bad-input message."""

from __future__ import annotations

import logging

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from advslam.data import TumSequence, camera_for
from advslam.data.tum import associate, interpolate_poses, read_groundtruth
from advslam.errors import DataError


def test_real_head_loads_150_frames_with_groundtruth(xyz_head):
    seq = TumSequence(xyz_head)
    assert len(seq) == 150
    assert seq.camera.name == "freiburg1"
    assert all(p is not None for p in seq.poses)
    f = seq[0]
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and 0.3 < np.median(f.depth[f.depth > 0]) < 5.0
    # RGB order: OpenCV reads BGR; the reader must flip it.
    bgr = cv2.imread(str(f.rgb_path))
    assert np.array_equal(f.rgb[..., 0], bgr[..., 2])
    # The frame's groundtruth is interpolated between the 100 Hz mocap samples around it.
    ts, gt = read_groundtruth(seq.groundtruth_path)
    k = np.searchsorted(ts, f.timestamp)
    assert ts[k - 1] <= f.timestamp <= ts[k]
    assert np.linalg.norm(f.pose[:3, 3] - gt[k, :3]) < 0.01


def test_one_to_one_association_drops_shared_depth(xyz_head):
    # TUM's associate.py rule pairs each depth image once; 6 RGB frames of the head then lose their depth.
    assert len(TumSequence(xyz_head, one_to_one=True)) == 144


def test_associate_nearest_and_one_to_one():
    a = np.array([0.0, 0.033, 0.066, 0.1])
    b = np.array([0.001, 0.05, 0.101])
    assert associate(a, b) == [(0, 0), (1, 1), (2, 1), (3, 2)]
    assert associate(a, b, one_to_one=True) == [(0, 0), (2, 1), (3, 2)]
    assert associate(a, b + 1.0) == []


def test_interpolation_slerps_between_samples():
    ts = np.array([0.0, 1.0])
    gt = np.array([[0, 0, 0, 0, 0, 0, 1], [2, 0, 0, 0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]], float)
    mid, outside = interpolate_poses(ts, gt, np.array([0.5, 2.0]), max_gap=2.0)
    assert np.allclose(mid[:3, 3], [1, 0, 0])
    # Half of a 90 degree yaw.
    assert np.isclose(np.degrees(np.arctan2(mid[1, 0], mid[0, 0])), 45.0)
    assert outside is None


def test_camera_from_name():
    assert camera_for("rgbd_dataset_freiburg2_desk").name == "freiburg2"
    assert camera_for("fr3_office").name == "freiburg3"
    with pytest.raises(DataError, match="cannot tell the camera"):
        camera_for("my_sequence")


# --- bad input: each message names the file (and line) and says what is wrong -----------------------------

@pytest.fixture
def tiny_seq(tmp_path: Path, xyz_head) -> Path:
    """A 5-frame copy of the real head that tests may break."""
    root = tmp_path / "rgbd_dataset_freiburg1_tiny"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    src = TumSequence(xyz_head, max_frames=5)
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for f in src:
        shutil.copy(f.rgb_path, root / "rgb" / f.rgb_path.name)
        shutil.copy(f.depth_path, root / "depth" / f.depth_path.name)
        rgb_lines.append(f"{f.timestamp:.6f} rgb/{f.rgb_path.name}")
        depth_lines.append(f"{float(f.depth_path.stem):.6f} depth/{f.depth_path.name}")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(sorted(set(depth_lines), key=lambda s: (s[0] != "#", s))) + "\n")
    shutil.copy(xyz_head / "groundtruth.txt", root / "groundtruth.txt")
    return root


def test_tiny_copy_is_valid(tiny_seq):
    assert len(TumSequence(tiny_seq)) == 5


def test_missing_list_file(tiny_seq):
    (tiny_seq / "depth.txt").unlink()
    with pytest.raises(DataError, match=r"depth\.txt: file not found"):
        TumSequence(tiny_seq)


def test_missing_image_names_list_line(tiny_seq):
    victim = sorted((tiny_seq / "rgb").iterdir())[2]
    victim.unlink()
    with pytest.raises(DataError, match=r"rgb\.txt:4: image .* not found"):
        TumSequence(tiny_seq)


def test_corrupt_png(tiny_seq):
    victim = sorted((tiny_seq / "rgb").iterdir())[1]
    victim.write_bytes(victim.read_bytes()[:200])
    seq = TumSequence(tiny_seq)
    with pytest.raises(DataError, match=rf"{victim.name}: cannot decode image"):
        seq[1]


def test_wrong_size(tiny_seq):
    victim = sorted((tiny_seq / "rgb").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(DataError, match=r"is 320x240, but camera freiburg1 is 640x480"):
        TumSequence(tiny_seq)[0]


def test_wrong_depth_bit_depth(tiny_seq):
    victim = sorted((tiny_seq / "depth").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((480, 640), np.uint8))
    with pytest.raises(DataError, match=r"must be 16-bit single-channel PNG"):
        TumSequence(tiny_seq)[0]


def test_unsorted_and_repeated_timestamps(tiny_seq, caplog):
    lines = (tiny_seq / "rgb.txt").read_text().splitlines()
    (tiny_seq / "rgb.txt").write_text("\n".join([lines[0], lines[2], lines[1]] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:3: unsorted timestamp"):
        TumSequence(tiny_seq)
    # a repeated stamp (as the official fr2 files have): accepted, the later row kept, one warning
    (tiny_seq / "rgb.txt").write_text("\n".join([lines[0], lines[1], lines[1]] + lines[3:]) + "\n")
    with caplog.at_level(logging.WARNING, logger="advslam.data.tum"):
        seq = TumSequence(tiny_seq)
    assert len(seq) == len([ln for ln in lines if not ln.startswith("#")]) - 1  # line 2 dropped, 1 repeated
    assert [r.getMessage() for r in caplog.records if "repeat" in r.getMessage()] == [
        f"{tiny_seq / 'rgb.txt'}: 1 timestamp(s) repeat the line before (first at line 3); accepted as TUM's "
        "tools and evo accept them: a sequence keeps the later row (TUM's associate.py), an evaluation gives evo "
        "every row"]


def test_no_pair_within_tolerance(tiny_seq):
    lines = (tiny_seq / "depth.txt").read_text().splitlines()
    shifted = [lines[0]] + [f"{float(ln.split()[0]) + 5.0:.6f} {ln.split()[1]}" for ln in lines[1:]]
    (tiny_seq / "depth.txt").write_text("\n".join(shifted) + "\n")
    with pytest.raises(DataError, match=r"no rgb/depth pair within max_difference=0.02 s"):
        TumSequence(tiny_seq)


def test_malformed_groundtruth_line(tiny_seq):
    lines = (tiny_seq / "groundtruth.txt").read_text().splitlines()
    lines[5] = " ".join(lines[5].split()[:6])
    (tiny_seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt:6: expected a timestamp and 7 numbers"):
        TumSequence(tiny_seq)
    lines[5] = "1305031101.2 1 2 3 a 0 0 1"
    (tiny_seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt:6: non-numeric"):
        TumSequence(tiny_seq)


def test_malformed_list_line(tiny_seq):
    with open(tiny_seq / "rgb.txt", "a") as fh:
        fh.write("9999999999.0 rgb/a.png extra\n")
    with pytest.raises(DataError, match=r"rgb\.txt:7: expected 'timestamp filename'"):
        TumSequence(tiny_seq)


@pytest.mark.parametrize("values,match", [
    ("1 2 3 nan 0 0 1", r"groundtruth\.txt:6: non-finite value 'nan'"),
    ("1 inf 3 0 0 0 1", r"groundtruth\.txt:6: non-finite value 'inf'"),
    ("1 2 3 0 0 0 0", r"groundtruth\.txt:6: zero quaternion"),
])
def test_non_finite_or_zero_quaternion_groundtruth(tiny_seq, values, match):
    # Accepted before, failing later inside scipy's Slerp/SVD far from the file.
    lines = (tiny_seq / "groundtruth.txt").read_text().splitlines()
    lines[5] = f"{lines[5].split()[0]} {values}"
    (tiny_seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=match):
        TumSequence(tiny_seq)


@pytest.mark.parametrize("kw,match", [({"start": -5}, "start=-5"), ({"max_frames": -1}, "max_frames=-1"),
                                      ({"max_frames": 0}, "max_frames=0"), ({"start": 1.5}, "start=1.5")])
def test_negative_or_fractional_frame_ranges_are_rejected(xyz_head, kw, match):
    with pytest.raises(DataError, match=match):
        TumSequence(xyz_head, **kw)


def test_a_bad_camera_json_is_one_line_naming_it(tiny_seq):
    (tiny_seq / "camera.json").write_text('{"name": "k", "fx": 500, "fy": 500, "cx": 320, "focal": 1}')
    with pytest.raises(DataError, match=r"camera\.json: missing field\(s\) \['cy'\]; unknown field\(s\) \['focal'\]"):
        TumSequence(tiny_seq)
    (tiny_seq / "camera.json").write_text('{"name": "k", ')
    with pytest.raises(DataError, match=r"camera\.json: not valid JSON"):
        TumSequence(tiny_seq)
