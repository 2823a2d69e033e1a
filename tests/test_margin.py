"""The margin study (:mod:`advslam.study.margin`): the grid varies one factor at a time from the study's system
class, a loss's inliers are read at the frame it began, and the summary states each setting's clean margin above its
own LOST gate and judges attack against noise by the one rule."""

from __future__ import annotations

import pandas as pd
import pytest

from advslam.errors import ConfigError
from advslam.study import margin


def test_the_grid_changes_one_factor_at_a_time():
    grid = margin.settings(["orbslam2", "full", "vo"], [1000, 4096, 250], relocalization_off=True)
    base = grid["orbslam2 k1000"]
    assert base == {"profile": "orbslam2", "top_k": 1000}
    for name, slam in grid.items():
        changed = {k for k in {**base, **slam} if slam.get(k, base.get(k)) != base.get(k)}
        assert len(changed) <= 1, name
    assert grid["orbslam2 k1000 no reloc"]["use_relocalization"] is False
    assert set(grid) == {"orbslam2 k1000", "full k1000", "vo k1000", "orbslam2 k4096", "orbslam2 k250",
                         "orbslam2 k1000 no reloc"}
    with pytest.raises(ConfigError, match="profile"):
        margin.settings(["gcn"])
    with pytest.raises(ConfigError, match="top_ks"):
        margin.settings(top_ks=[0])


def test_lost_inliers_are_read_where_each_loss_began(tmp_path):
    csv = tmp_path / "frames.csv"
    pd.DataFrame({"state": ["TRACKED", "TRACKED", "LOST", "LOST", "TRACKED", "LOST"],
                  "n_inliers": [200, 120, 12, 0, 90, 8]}).to_csv(csv, index=False)
    assert margin.lost_inliers(csv) == [12.0, 8.0]


def _rows(setting: str, profile: str, attack_lost, control_lost, clean_p5: float):
    rows = []
    for s, (a, c) in enumerate(zip(attack_lost, control_lost)):
        for name, lost, p5 in ((margin.CLEAN, 0.0, clean_p5), (margin.ATTACK, a, 20.0), (margin.CONTROL, c, 25.0)):
            rows.append({"setting": setting, "start": 0, "attack": name, "seed": s, "lost_pct": lost,
                         "median_inliers": p5 + 40, "p5_inliers": p5, "ate_rmse": 0.01 + lost / 1e3,
                         "lost_at_inliers": [11.0] if lost else [], "profile": profile})
    return rows


def test_summary_reads_margin_against_the_settings_own_gate_and_judges_by_the_one_rule():
    grid = {"orbslam2 k1000": {"profile": "orbslam2", "top_k": 1000}, "vo k1000": {"profile": "vo", "top_k": 1000}}
    df = pd.DataFrame(_rows("orbslam2 k1000", "orbslam2", [50, 60, 55, 45, 52], [0, 3, 0, 2, 1], 80.0)
                      + _rows("vo k1000", "vo", [1, 0, 2, 0, 1], [0, 1, 2, 1, 0], 300.0))
    s = margin.summarize(df, grid).set_index("setting")
    from advslam.slam.config import SlamConfig

    thin, thick = s.loc["orbslam2 k1000"], s.loc["vo k1000"]
    assert thin["gate"] == SlamConfig(profile="orbslam2").min_inliers
    assert thin["margin_p5"] == pytest.approx(80.0 - thin["gate"])
    assert thin["lost_verdict"] == "larger" and thin["effect_lost_pct"] == pytest.approx(51.2)
    assert thick["lost_verdict"] == "no effect" and thick["lost_mde"] > 0
    assert thin["lost_at_inliers"] == [11.0] * 8  # the attack's five losses and the control's three
    lines = margin.sentences(s.reset_index(), "here")
    assert len(lines) == 2 and "more than noise" in lines[0] and "could have seen" in lines[1]
    with pytest.raises(ConfigError, match="lacks"):
        margin.summarize(df.drop(columns=["p5_inliers"]))
