"""White box vs transfer (:mod:`advslam.study.whitebox`): the summary pairs every attack with the luma-matched control
of the same seed; bad inputs fail with one ConfigError before any run; a real tiny comparison on the synthetic
sequence runs every (attack, seed), the white box lowers the median inliers below the clean run's, and a second
call reads every run back (no new gradient, nothing rerun)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from advslam.study import whitebox
from advslam.errors import ConfigError
from advslam.report.stats import mean_ci


def _table(inliers: dict[str, list[float]], kinds: dict[str, str]) -> pd.DataFrame:
    rows = [{"attack": a, "kind": kinds[a], "method": "m", "surrogate": "-", "seed": s, "median_inliers": v,
             "lost_pct": 10.0 * s, "ate_rmse": 0.01 * (s + 1)}
            for a, vals in inliers.items() for s, v in enumerate(vals)]
    return pd.DataFrame(rows)


def test_summarize_pairs_each_seed_with_its_control():
    control = [200.0, 100.0, 160.0, 120.0]
    wb = [10.0, 8.0, 12.0, 9.0]
    df = _table({whitebox.CONTROL: control, "white box": wb, "t": [150.0, 90.0, 150.0, 100.0]},
                {whitebox.CONTROL: "control", "white box": "white box", "t": "transfer"})
    df = df.sample(frac=1.0, random_state=0)  # pairing goes by seed, not by row order
    s = whitebox.summarize(df).set_index("attack")
    ratios = np.array(wb) / np.array(control)
    expected = mean_ci(ratios)
    r = s.loc["white box"]
    assert r["ratio_mean"] == pytest.approx(expected.mean)
    assert (r["ratio_ci_low"], r["ratio_ci_high"]) == pytest.approx((expected.low, expected.high))
    # paired by seed: not the ratio of the means
    assert r["ratio_mean"] != pytest.approx(np.mean(wb) / np.mean(control))
    assert r["ratio_ci_low"] <= r["ratio_mean"] <= r["ratio_ci_high"]
    assert r["median_inliers_mean"] == pytest.approx(np.mean(wb))
    assert r["lost_pct_mean"] == pytest.approx(np.mean([0, 10, 20, 30]))
    assert bool(r["goal_met"]) is (expected.high <= whitebox.GOAL_RATIO)  # the whole CI, not the mean
    assert (r["ratio_median"], r["ratio_min"], r["ratio_max"]) == pytest.approx(
        (np.median(ratios), ratios.min(), ratios.max()))
    assert r["verdict"] == "smaller" and not r["single_run"]
    assert s.loc["t", "goal_met"] is None and s.loc[whitebox.CONTROL, "ratio_mean"] == pytest.approx(1.0)
    assert list(s.index) == list(s.sort_values("ratio_mean").index)  # strongest first


def test_summarize_needs_a_control_for_every_seed():
    df = _table({whitebox.CONTROL: [100.0, 90.0], "a": [50.0, 40.0, 30.0]},
                {whitebox.CONTROL: "control", "a": "transfer"})
    with pytest.raises(ConfigError, match="seed"):
        whitebox.summarize(df)
    with pytest.raises(ConfigError, match="no .* rows to divide by"):
        whitebox.summarize(df[df["attack"] == "a"])


@pytest.mark.parametrize("kw, match", [
    ({"ladder": ["no such rung"]}, "unknown ladder rung"),
    ({"front_end": "orb"}, "no white box"),
    ({"seeds": []}, "seed"),
    ({"frames": 1}, "frames=1"),
])
def test_compare_rejects_bad_input_before_running(kw, match, tmp_path):
    with pytest.raises(ConfigError, match=match):
        whitebox.compare(tmp_path / "no_sequence", runs_dir=tmp_path / "runs", **kw)
    assert not (tmp_path / "runs").exists()


def test_every_ladder_rung_is_a_valid_attack():
    configs = whitebox.attacks(eps=0.03, steps=3, seed=1, front_end="xfeat", ladder=whitebox.LADDER)
    assert set(whitebox.LADDER_NAMES) <= set(configs)
    assert {k for k, _ in configs.values()} == {"clean", "white box", "transfer", "control"}
    assert configs[whitebox.CONTROL][1].channels == "shared"


def test_a_tiny_comparison_on_the_synthetic_sequence(tmp_path, monkeypatch):
    from advslam.data.synth import ensure_synthetic

    monkeypatch.setenv("ADVSLAM_CACHE", str(tmp_path / "cache"))  # a cold bank
    seq = ensure_synthetic(frames=24, seed=0, root=tmp_path / "synth")
    kw = dict(frames=6, steps=1, seeds=(0, 1), ladder=["fgsm mnv2"], runs_dir=tmp_path / "runs")
    df = whitebox.compare(seq, **kw)
    names = [whitebox.CLEAN, whitebox.WHITE_BOX, "fgsm mnv2", whitebox.CONTROL, whitebox.NOISE]
    assert sorted(zip(df["attack"], df["seed"])) == sorted((a, s) for a in names for s in (0, 1))
    by = df.set_index(["attack", "seed"])
    for s in (0, 1):
        assert by.loc[(whitebox.WHITE_BOX, s), "median_inliers"] < by.loc[(whitebox.CLEAN, s), "median_inliers"]
    # FGSM is deterministic: its bank key ignores the seed, so seed 1 reuses seed 0's gradients.
    assert by.loc[("fgsm mnv2", 0), "gradients"] > 0 and by.loc[("fgsm mnv2", 1), "gradients"] == 0
    assert not df["cached"].any()
    bank = sorted(p for p in (tmp_path / "cache").rglob("*") if p.is_file())
    again = whitebox.compare(seq, **kw)
    assert sorted(p for p in (tmp_path / "cache").rglob("*") if p.is_file()) == bank  # no new gradient stored
    assert again["cached"].all()
    pd.testing.assert_frame_equal(again.drop(columns="cached"), df.drop(columns="cached"))
    assert len(whitebox.summarize(df)) == len(names)
