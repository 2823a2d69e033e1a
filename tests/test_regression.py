"""Regression guard: the SLAM numbers on the shared fr1_xyz head do not move under refactoring.

``tests/data/slam_orb_xyz_head150.json`` holds ``advslam slam``'s metrics and trajectory hash, one entry per
numerics fingerprint (:mod:`goldens`). The deterministic default mode is bit-reproducible on one machine
(Open3D on one thread, BA landing at fixed frames), so on a machine with an entry the comparison is exact: any
difference is a change of SLAM behaviour. On another CPU or library build it is within cross-machine rounding;
``python tests/test_regression.py --write`` records this machine's entry (commit it with the reason). After a
deliberate change of SLAM behaviour, drop the other entries: they describe the old behaviour.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from goldens import assert_matches, record  # noqa: E402

GOLDEN = Path(__file__).parent / "data" / "slam_orb_xyz_head150.json"


def _run(shared, out: Path) -> tuple[dict, str]:
    from advslam.cli import main

    golden = json.loads(GOLDEN.read_text())
    seq = shared(golden["command"][1])
    assert main([golden["command"][0], str(seq), *golden["command"][2:], "--out", str(out), "--no-progress"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics, hashlib.sha256((out / "trajectory.txt").read_bytes()).hexdigest()


@pytest.mark.shared
@pytest.mark.slow
def test_slam_on_the_head_is_bit_identical_to_the_recorded_run(shared, tmp_path):
    golden = json.loads(GOLDEN.read_text())
    metrics, traj_sha = _run(shared, tmp_path / "run")
    got = {k: metrics.get(k) for k in golden["keys"]}
    assert_matches(golden, "metrics", got,
                   lambda mine: got == mine["metrics"] and traj_sha == mine["trajectory_sha256"],
                   "the SLAM numbers on the xyz head", "`python tests/test_regression.py --write`")


if __name__ == "__main__" and "--write" in sys.argv:
    import tempfile

    from advslam.core.paths import shared_dir

    with tempfile.TemporaryDirectory() as tmp:
        metrics, traj_sha = _run(lambda rel: shared_dir() / rel, Path(tmp) / "run")
    golden = json.loads(GOLDEN.read_text())
    golden = record(golden, {"metrics": {k: metrics[k] for k in golden["keys"]}, "trajectory_sha256": traj_sha})
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
