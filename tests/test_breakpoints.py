"""Break-point analysis: the log-eps search finds a known break point, reports None and the margin when nothing
breaks, pairs the advantage by seed, and runs end to end on real frames."""

from __future__ import annotations

import csv
import math

import pytest

from advslam.study.breakpoints import (EPS_MAX, EPS_MIN, LOST_FRACTION, FrameStats, SeedBreakPoint, find_break_point,
                                 frame_stats, summarize_cell)
from advslam.errors import ConfigError, EvalError


def step_response(eps_true: float, calls: list | None = None):
    """A fake run: every frame LOST above eps_true, none below; inliers fall linearly with eps."""
    def run_at(eps: float) -> FrameStats:
        if calls is not None:
            calls.append(eps)
        broken = eps >= eps_true
        return FrameStats(20, 200 * (1 - eps / EPS_MAX) + 1, 100 * (1 - eps / EPS_MAX), 1.0 if broken else 0.0)
    return run_at


@pytest.mark.parametrize("eps_true", [0.007, 0.03, 0.12, 0.29])
@pytest.mark.parametrize("rel_tol", [0.1, 0.35])
def test_search_finds_a_known_break_point_to_the_relative_tolerance(eps_true, rel_tol):
    calls: list[float] = []
    bp = find_break_point(step_response(eps_true, calls), rel_tol=rel_tol)
    assert eps_true <= bp.eps_star <= eps_true * (1 + rel_tol) * (1 + 1e-5)
    assert bp.curve[bp.eps_star].lost_fraction >= LOST_FRACTION
    assert calls[0] == EPS_MAX and calls[1] == pytest.approx(EPS_MIN, rel=1e-5)  # both ends first
    assert len(calls) == len(set(calls)) == len(bp.curve)  # each eps run once
    assert bp.monotone and not bp.below_min
    assert all(EPS_MIN <= e <= EPS_MAX for e in calls)


def test_a_budget_that_never_breaks_gives_none_and_the_margin_left():
    point = find_break_point(step_response(0.5), seed=0)
    assert point.eps_star is None and len(point.curve) == 2 and EPS_MAX in point.curve
    cell = summarize_cell([point, find_break_point(step_response(0.5), seed=1)], min_inliers=30)
    assert cell["eps_star"] is None and cell["advantage"] is None
    top = point.curve[EPS_MAX]
    assert cell["margin"]["lost_pct_short"] == pytest.approx(100 * LOST_FRACTION)
    assert cell["margin"]["p5_inliers_above_gate"] == pytest.approx(top.p5_inliers - 30)
    assert cell["margin"]["seeds_unbroken"] == 2


def test_searches_of_the_same_attack_share_grid_points():
    # Two profiles breaking at nearby eps visit the same eps values until they part: the bank serves the second.
    a, b = find_break_point(step_response(0.05)), find_break_point(step_response(0.06))
    shared = set(a.curve) & set(b.curve)
    assert EPS_MAX in shared and len(shared) >= 2


def test_advantage_is_paired_by_seed_with_a_ci_over_seeds():
    ratio = 4.0
    attack = [find_break_point(step_response(0.02 + 0.002 * s), seed=s, rel_tol=0.05) for s in range(5)]
    noise = [find_break_point(step_response(ratio * (0.02 + 0.002 * s)), seed=s, rel_tol=0.05) for s in range(5)]
    cell = summarize_cell(attack, noise[::-1])  # order does not matter, seeds do
    per_seed = [n.eps_star / a.eps_star for a, n in zip(attack, noise)]
    assert cell["advantage"] == pytest.approx(sum(per_seed) / len(per_seed), abs=1e-4)
    low, high = cell["ci95"]
    assert low <= cell["advantage"] <= high
    assert ratio / 1.05 <= cell["advantage"] <= ratio * 1.05
    assert cell["eps_star_noise"] == pytest.approx(sum(n.eps_star for n in noise) / 5, abs=1e-6)
    eps0 = [c for c in summarize_cell(attack, noise, clean=[FrameStats(20, 300, 200, 0.0)])["curve"]
            if c["eps"] == 0.0]
    assert eps0 and eps0[0]["median_inliers"] == 300


def test_noise_that_never_breaks_gives_a_lower_bound_on_the_advantage():
    attack = [find_break_point(step_response(0.03), seed=s) for s in range(2)]
    noise = [find_break_point(step_response(1.0), seed=s) for s in range(2)]
    cell = summarize_cell(attack, noise)
    assert cell["advantage"] is None and cell["eps_star_noise"] is None
    assert cell["advantage_at_least"] == pytest.approx(EPS_MAX / cell["eps_star"], rel=1e-3)
    assert cell["margin_noise"]["seeds_unbroken"] == 2 and cell["noise_seeds_broken"] == 0


def test_noise_broken_on_some_seeds_gives_a_lower_bound_with_its_ci_never_a_clean_bound():
    from advslam.study.breakpoints import sentences, table_rows

    attack = [find_break_point(step_response(0.03), seed=s) for s in range(5)]
    noise = [find_break_point(step_response(0.2 if s == 0 else 1.0), seed=s) for s in range(5)]
    cell = summarize_cell(attack, noise)
    assert cell["noise_seeds_broken"] == 1 and cell["advantage_lower_bound"]
    assert "advantage_at_least" not in cell and cell["ci95"] is None  # censored: a bound, no CI
    table = {"orbslam2": {"xfeat": {"transfer": cell}}}
    (line,) = sentences(table_rows(table), "seq")
    assert "noise broke tracking on 1 of 5 seeds" in line and "at least" in line and "no seed" not in line
    assert "one LOST frame is 5 % LOST" in line  # 20 frames: a caveat, not a verdict over >= 100 frames


def test_a_break_at_the_smallest_budget_and_a_falling_response_are_reported():
    low = find_break_point(lambda eps: FrameStats(100, 10, 5, 0.5))
    assert low.below_min and low.eps_star == pytest.approx(EPS_MIN, rel=1e-5) and len(low.curve) == 2
    falling = find_break_point(lambda eps: FrameStats(100, 10, 5, 0.5 if eps < 0.1 else 0.0), seed=3)
    assert not falling.monotone and falling.eps_star == pytest.approx(EPS_MIN, rel=1e-5)
    cell = summarize_cell([falling])
    assert cell["nonmonotone_seeds"] == [3]


def test_unpaired_seeds_and_bad_options_are_refused():
    a = [SeedBreakPoint(0, 0.1, {EPS_MAX: FrameStats(5, 0, 0, 1.0)})]
    n = [SeedBreakPoint(1, 0.2, {EPS_MAX: FrameStats(5, 0, 0, 1.0)})]
    with pytest.raises(ConfigError, match="seeds"):
        summarize_cell(a, n)
    with pytest.raises(ConfigError, match="rel_tol"):
        find_break_point(step_response(0.1), rel_tol=0)
    with pytest.raises(ConfigError, match="eps_min"):
        find_break_point(step_response(0.1), eps_min=0.5)


def test_frame_stats_reads_a_frames_csv(tmp_path):
    path = tmp_path / "frames.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "state", "n_inliers"])
        w.writerows([[i, "LOST" if i < 2 else "TRACKING", 10 * i] for i in range(20)])
    s = frame_stats(path)
    assert s.frames == 20 and s.lost_fraction == pytest.approx(0.1)
    assert s.median_inliers == pytest.approx(95.0)
    (tmp_path / "bad.csv").write_text("index,inliers\n0,3\n")
    with pytest.raises(EvalError, match="bad.csv"):
        frame_stats(tmp_path / "bad.csv")


def test_search_runs_on_real_frames(xyz_head, tmp_path):
    """Plumbing: the search drives run_experiment (orb, 4 real frames, the noise control) and reads frames.csv."""
    from advslam.attacks.config import AttackConfig
    from advslam.study.experiment import run_experiment

    def run_at(eps: float) -> FrameStats:
        r = run_experiment(xyz_head, AttackConfig(method="noise", channels="shared", eps=eps, seed=0),
                           tmp_path / f"eps{eps:g}", features="orb", max_frames=4,
                           slam_overrides={"profile": "vo"}, progress=False)
        return frame_stats(r.out_dir / "frames.csv")

    bp = find_break_point(run_at, rel_tol=3.0)  # 4 runs: both ends and two midpoints at most
    assert EPS_MAX in bp.curve and all(s.frames == 4 for s in bp.curve.values())
    broke = bp.curve[EPS_MAX].lost_fraction >= LOST_FRACTION
    assert (bp.eps_star is not None) == broke
    if broke:
        assert bp.curve[bp.eps_star].lost_fraction >= LOST_FRACTION
    assert math.isfinite(bp.curve[EPS_MAX].median_inliers)


def test_break_point_table_pairs_seeds_reuses_runs_and_flattens(xyz_head, tmp_path):
    """The notebook's and the benchmark's table: clean + noise search per seed, paired cells, rerun reuses every
    run (no new run directory), and the flat rows carry one row per (profile, front end, attack)."""
    from advslam.study.breakpoints import break_point_table, curve_rows, table_rows

    lines: list[str] = []
    kw = dict(frames=4, seeds=(0, 1), profiles=("vo",), features=("orb",), attacks=("noise", "whitebox"),
              rel_tol=3.0)
    record: list[dict] = []
    table = break_point_table(xyz_head, tmp_path, log=lines.append, record=record, **kw)
    cell = table["vo"]["orb"]
    assert list(cell) == ["noise"]  # orb has no network of its own: the white box is skipped, and said so
    assert any("no white box" in line for line in lines)
    assert cell["noise"]["seeds"] == [0, 1] and cell["noise"]["curve"][0]["eps"] == 0.0  # the clean runs
    runs = sorted(p.parent for p in tmp_path.rglob("frames.csv"))
    assert len(runs) == sum(1 for line in lines if "seed" in line) == len(record)
    assert all(r["code_version"] and r["git_sha"] for r in record)  # what the notebook's provenance scrap holds
    again: list[str] = []
    assert break_point_table(xyz_head, tmp_path, log=again.append, **kw) == table
    assert sorted(p.parent for p in tmp_path.rglob("frames.csv")) == runs
    rows = table_rows(table)
    assert [(r["profile"], r["features"], r["attack"], r["seeds"]) for r in rows] == [("vo", "orb", "noise", 2)]
    assert {r["attack"] for r in curve_rows(table)} == {"noise"}
    with pytest.raises(ConfigError, match="unknown"):
        break_point_table(xyz_head, tmp_path, attacks=("fgsm",))
