"""The notebooks' API (advslam.study.notebook) and the figure module's backend choice, without running SLAM."""

from __future__ import annotations

import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from advslam.study import notebook as study
from advslam.errors import ConfigError, DataError


def test_rate_values_are_the_rates_as_numbers() -> None:
    rates = [None, "1", "1/2", "1/3", "1/7"]
    assert study.rate_values(rates) == [None] + [float(Fraction(r)) for r in rates[1:]]
    with pytest.raises(ConfigError):
        study.rate_values(["2/3"])  # not 1/n: the rate schedule's own check


def test_ate_increase_is_over_the_clean_run() -> None:
    df = pd.DataFrame({"method": ["fgsm", "none", "noise"], "ate_mean_origin_m": [0.5, 0.25, 0.125]})
    assert list(study.ate_increase(df)) == [0.25, 0.0, -0.125]
    with pytest.raises(DataError, match="no clean baseline"):
        study.ate_increase(df[df["method"] != "none"])


def test_repeatability_counts_clean_keypoints_found_again() -> None:
    kp = np.array([[10.0, 10.0], [50.0, 50.0], [90.0, 20.0], [30.0, 70.0]])
    assert study.repeatability(kp, kp) == 1.0
    moved = kp.copy()
    moved[:2] += 10.0  # two of four moved beyond 3 px
    assert study.repeatability(kp, moved) == 0.5
    assert study.repeatability(kp, moved, radius=20.0) == 1.0
    assert study.repeatability(kp, np.empty((0, 2))) == 0.0


def test_glue_runs_glues_the_lead_then_the_standard_columns_and_shows_a_readers_view(monkeypatch) -> None:
    import scrapbook

    glued = {}
    monkeypatch.setattr(scrapbook, "glue", lambda name, value: glued.setdefault(name, value))
    cols = ["sequence", "modality", *study.GLUE_COLUMNS]
    df = pd.DataFrame([{c: i for i, c in enumerate(cols + ["out_dir"])}])
    df.loc[0, "ate_rmse_se3_m"] = float("nan")
    shown = study.glue_runs("depth", df, lead=("sequence", "modality"))
    # the scrap keeps every column (the report's provenance check reads code_version and git_sha) ...
    assert list(glued["depth"][0]) == cols and glued["depth"][0]["ate_rmse_se3_m"] is None
    # ... the notebook's body shows what a reader needs: no provenance, no column empty on every row
    assert list(shown.columns) == [c for c in cols if c not in ("code_version", "git_sha", "ate_rmse_se3_m")]


def test_run_grid_takes_only_summary_keys_the_experiment_writes() -> None:
    from advslam.study.experiment import summarize

    keys = ("linf", "l2", "psnr_db", "grey_rel_eps", "channel_sign_agreement", "depth_linf_m", "depth_mean_abs_m",
            "depth_budget_m", "depth_linf_sigma")
    rows = [{"attacked": 1, **{k: 0.5 for k in keys}}, {"attacked": 0}]
    written = summarize(rows, SimpleNamespace(records=[SimpleNamespace(n_inliers=7)]))
    assert set(study.SUMMARY) <= set(written), set(study.SUMMARY) - set(written)


def test_setup_resolves_the_sequence_and_the_surrogate(tmp_path: Path) -> None:
    seq = tmp_path / "rgbd_dataset_freiburg1_desk"
    seq.mkdir()
    (seq / "rgb.txt").write_text("")
    ctx = study.setup(str(seq), frames=10, surrogate="random", features="orb")
    assert (ctx.seq_name, ctx.seq_dir, ctx.gt_path) == ("fr1_desk", seq, seq / "groundtruth.txt")
    assert ctx.surrogate == study.RANDOM_SURROGATE and ctx.frames == 10
    assert "fr1_desk" in ctx._repr_markdown_()
    assert study.setup(str(seq)).surrogate is None
    with pytest.raises(DataError, match="no runs_dir"):
        ctx.run({"baseline": study.AttackConfig()})
    with pytest.raises(DataError, match="neither synthetic"):
        study.setup(str(tmp_path / "missing"))


def test_auto_detector_is_the_oracle_on_synthetic_else_the_shared_yolo(monkeypatch) -> None:
    import advslam.core.paths
    from advslam.detect.download import offline_alternative

    assert study.resolve_detector("auto", "synthetic") == "oracle"
    assert study.resolve_detector("onnx:/m.onnx", "synthetic") == "onnx:/m.onnx"
    monkeypatch.setenv("ADVSLAM_SHARED", "/assets")
    assert study.resolve_detector("auto", "fr1_desk") == offline_alternative()
    assert offline_alternative().startswith("darknet:/assets/models/detect/yolo-fastest")
    monkeypatch.setattr(advslam.core.paths, "shared_dir", lambda: None)
    with pytest.raises(DataError, match="ADVSLAM_SHARED"):
        study.resolve_detector("auto", "fr1_desk")


def _backend(env: dict, pre: str = "") -> str:
    code = f"{pre}import advslam.report.figures, matplotlib; print(matplotlib.get_backend())"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_figures_leave_a_kernels_inline_backend_alone() -> None:
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    assert _backend(env).lower() == "agg"  # headless: off-screen
    inline = "module://matplotlib_inline.backend_inline"
    # What ipykernel does before a notebook's first cell: set MPLBACKEND (and it is imported).
    assert _backend({**env, "MPLBACKEND": inline}, pre="import ipykernel; ") == inline


def test_modality_figure_has_one_bar_per_channel_and_method() -> None:
    from advslam.report.figures import modality_figure

    df = pd.DataFrame({"method": ["none"] + ["fgsm", "noise", "noise"] * 2,
                       "modality": ["rgb"] + ["rgb"] * 3 + ["depth"] * 3,
                       "ate_increase_m": [0.0, 0.3, 0.1, 0.2, 0.5, 0.0, 0.1]})
    fig = modality_figure(df, title="t")
    ax = fig.axes[0]
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == sorted([0.3, 0.15, 0.5, 0.05])  # the noise bars are the mean over seeds
    assert {t.get_text() for t in ax.get_xticklabels()} == {"rgb", "depth"}


def _fake_run(root: Path, states: list[str], works: list[int], keyframes: tuple[int, ...]) -> Path:
    """A run directory with trajectory.txt (a straight line), frames.csv and attack.csv."""
    from advslam.attacks.schedules import make_schedule

    root.mkdir(parents=True)
    n = len(states)
    ts = 100.0 + np.arange(n) / 30
    lines = [f"{t:.6f} {0.01 * i:.4f} {0.002 * i:.4f} 0 0 0 0 1" for i, t in enumerate(ts)]
    (root / "trajectory.txt").write_text("\n".join(lines) + "\n")
    (root.parent / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    stages = {c: 0.01 for c in ("t_features", "t_matching", "t_pnp", "t_odometry", "t_ba")}
    frames = pd.DataFrame({"index": range(n), "timestamp": ts, "state": states, "work": works,
                           "keyframe": [i in keyframes for i in range(n)], **stages,
                           "t_total": np.asarray(works, float) / 1000})
    frames.to_csv(root / "frames.csv", index=False)
    s = make_schedule("time", signal="work")
    for rec in frames.to_dict(orient="records"):
        s.decide(rec["index"], None)
        s.observe(rec["index"], rec)
    pd.DataFrame({"index": range(n), "attacked": [int(i in s.attacked) for i in range(n)]}).to_csv(
        root / "attack.csv", index=False)
    return root


def test_trajectory_figure_draws_untracked_stretches_as_gaps(tmp_path: Path) -> None:
    from advslam.report.figures import trajectory_figure

    states = ["TRACKED"] * 4 + ["LOST"] * 3 + ["TRACKED"] * 5
    run = _fake_run(tmp_path / "run", states, [0] + [100] * 11, (0, 2))
    fig = trajectory_figure(tmp_path / "groundtruth.txt", {"attacked": run / "trajectory.txt"})
    line = fig.axes[0].get_lines()[0]
    gaps = np.isnan(np.asarray(line.get_xdata(), float))
    assert list(gaps) == [s != "TRACKED" for s in states]
    assert f"{100 * 3 / 12:.0f} % untracked" in line.get_label()


def test_fig5_moving_average_is_the_schedules_and_attacked_frames_are_shaded(tmp_path: Path) -> None:
    from advslam.report.figures import moving_average, time_adaptive_figure

    works = [0, 300, 400, 450, 500, 520, 480, 530, 470, 600, 400, 610]
    run = _fake_run(tmp_path / "run", ["TRACKED"] * 12, works, (0, 3))
    frames = pd.read_csv(run / "frames.csv")
    ma = moving_average(frames, "work")
    assert ma[:5].isna().all()  # before the second keyframe (3) and the frame after it: no reference
    assert ma[5] == np.mean(works[3:4]) and ma[11] == np.mean(works[3:10])
    attacked = pd.read_csv(run / "attack.csv")["attacked"].to_numpy()
    decided = ma.notna().to_numpy()
    assert list(attacked[decided]) == [int(works[i - 1] > ma[i]) for i in np.flatnonzero(decided)]
    fig = time_adaptive_figure(run, run, tmp_path / "groundtruth.txt", signal="work")
    assert len(fig.axes) == 3  # time, per-frame ATE (attacked and clean), work
    # shaded on the panel of the signal that picked the frames, and only there
    assert len(fig.axes[2].patches) == attacked.sum() > 0 and len(fig.axes[0].patches) == 0
    wall = time_adaptive_figure(run, run, tmp_path / "groundtruth.txt", signal="wall")
    assert len(wall.axes[0].patches) == attacked.sum() and len(wall.axes[2].patches) == 0
    assert [ln.get_label() for ln in fig.axes[1].get_lines()] == ["attacked run", "clean run"]


def test_stage_timeline_stacks_every_stage_over_the_clean_total(tmp_path: Path) -> None:
    from advslam.report.figures import STAGES, stage_timeline_figure

    run = _fake_run(tmp_path / "run", ["TRACKED"] * 6, [0, 10, 20, 30, 40, 50], (0, 2))
    fig = stage_timeline_figure({"fgsm all": run, "fgsm time": run}, run)
    assert len(fig.axes) == 2
    assert len(fig.axes[0].collections) == len(STAGES)  # one stacked band per stage
    assert fig.axes[0].get_lines()[0].get_label() == "clean run, total"


def test_keypoint_stats_count_correct_matches_of_the_clean_keypoints() -> None:
    from advslam.slam.features import Features

    rng = np.random.default_rng(0)
    kp = rng.uniform(0, 100, (8, 2)).astype(np.float32)
    desc = rng.normal(size=(8, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    clean = Features(kp, np.ones(8, np.float32), desc)
    moved = kp.copy()
    moved[:2] += 50  # two keypoints found elsewhere: matched, but not a correct correspondence
    stats = study.keypoint_stats(clean, Features(moved, np.ones(8, np.float32), desc))
    assert stats["n_clean"] == stats["n_attacked"] == 8
    assert stats["matched_frac"] == 6 / 8 and stats["repeatability"] == study.repeatability(kp, moved)
    assert study.keypoint_stats(clean, clean)["matched_frac"] == 1.0


def test_slam_overrides_get_a_run_directory_of_their_own_and_the_default_keeps_its_own() -> None:
    attack = study.AttackConfig()
    plain = study.run_dir("runs", "seq", attack, "xfeat", 20)
    assert plain == study.run_dir("runs", "seq", attack, "xfeat", 20, {})  # no overrides: the old key
    seeded = {s: study.run_dir("runs", "seq", attack, "xfeat", 20, {"seed": s}) for s in (1, 2)}
    assert len({plain, *seeded.values()}) == 3 and all(p.parent == plain.parent for p in seeded.values())


def test_clean_spread_runs_the_clean_run_once_per_ransac_seed(tmp_path: Path) -> None:
    ctx = study.setup("synthetic", frames=6, runs_dir=tmp_path, features="orb")
    spread = ctx.clean_spread([0, 3])
    assert list(spread["slam_seed"]) == [0, 3] and set(spread["method"]) == {"none"}
    assert ctx.clean_spread([0])["out_dir"].iloc[0] == spread["out_dir"].iloc[0]  # seed 0: the grid's baseline
    with pytest.raises(ConfigError, match="at least one"):
        ctx.clean_spread([])
