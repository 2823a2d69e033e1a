"""The cross-machine comparison of the regression goldens (tests/goldens.py), on the entries recorded."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from goldens import close_across_machines, record  # noqa: E402

DATA = Path(__file__).parent / "data"


def test_the_recorded_machines_agree_within_cross_machine_rounding():
    for name, field in (("slam_orb_xyz_head150.json", "metrics"), ("quickstart_smoke_scraps.json", "scraps")):
        entries = json.loads((DATA / name).read_text())["recorded"]
        assert len(entries) >= 1
        for a in entries:
            for b in entries:
                assert close_across_machines(a[field], b[field]), (name, a["numerics"], b["numerics"])


def test_a_real_change_is_not_rounding():
    want = {"ate_rmse_se3_m": 0.0105, "untracked_pct": 0.0, "n_frames": 150, "n_keyframes": 18,
            "rows": [{"median_inliers": 636.5, "method": "fgsm"}]}
    assert close_across_machines(dict(want), want)
    assert not close_across_machines({**want, "ate_rmse_se3_m": 0.0125}, want)  # 2 mm
    assert not close_across_machines({**want, "untracked_pct": 2.0}, want)
    assert not close_across_machines({**want, "n_frames": 149}, want)
    assert close_across_machines({**want, "n_keyframes": 19}, want)  # one keyframe more: rounding can do that
    assert not close_across_machines({**want, "n_keyframes": 22}, want)
    assert not close_across_machines({**want, "rows": [{"median_inliers": 500.0, "method": "fgsm"}]}, want)
    assert not close_across_machines({**want, "rows": [{"median_inliers": 636.5, "method": "pgd"}]}, want)
    assert not close_across_machines({k: v for k, v in want.items() if k != "n_frames"}, want)


def test_record_replaces_only_this_machines_entry(monkeypatch):
    import goldens

    monkeypatch.setattr(goldens, "this_machine", lambda: {"numerics": "b", "cpu": []})
    g = {"recorded": [{"numerics": "a", "v": 1}, {"numerics": "b", "v": 2}]}
    assert record(g, {"v": 3})["recorded"] == [{"numerics": "a", "v": 1}, {"numerics": "b", "cpu": [], "v": 3}]
    assert record({}, {"v": 4})["recorded"] == [{"numerics": "b", "cpu": [], "v": 4}]
