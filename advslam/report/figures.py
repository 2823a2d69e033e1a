"""The study's figures as matplotlib functions (the notebooks call them; each returns its Figure).

In a Jupyter kernel the figures are shown inline (the kernel's backend is left alone, so executed notebooks
embed them); :func:`save_figure` also writes each one as a PNG for the report.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

# Off-screen drawing only where nobody chose a backend: a Jupyter kernel has its inline backend (ipykernel
# sets MPLBACKEND), and switching it to Agg would leave every figure cell of an executed notebook empty.
if "ipykernel" not in sys.modules and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

logger = logging.getLogger(__name__)


def save_figure(fig: plt.Figure, figures_dir: str | Path, name: str, dpi: int = 120) -> Path:
    """Save ``fig`` as ``figures_dir/name.png`` (directories created)."""
    path = Path(figures_dir) / f"{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    return path


def perturbation_figure(clean: np.ndarray, perturbations: Mapping[float, np.ndarray], title: str = "") -> plt.Figure:
    """Study's Fig. 2: the original frame, the perturbation (sign, shown in [0, 1]) and the attacked frame
    for every ``eps`` of ``perturbations`` (eps -> float HxWx3 delta in image units)."""
    eps_list = sorted(perturbations)
    fig, axes = plt.subplots(1, 2 + len(eps_list), figsize=(3.2 * (2 + len(eps_list)), 3))
    axes[0].imshow(clean)
    axes[0].set_title("original")
    first = perturbations[eps_list[0]]
    axes[1].imshow(np.clip(0.5 + 0.5 * np.sign(first), 0, 1))
    axes[1].set_title("perturbation (sign)")
    for ax, eps in zip(axes[2:], eps_list):
        adv = np.clip(clean.astype(np.float32) / 255 + perturbations[eps], 0, 1)
        ax.imshow(adv)
        ax.set_title(f"ε = {eps:g}")
    for ax in axes:
        ax.axis("off")
    fig.suptitle(title)
    return fig


def _origin_aligned(gt_path: str | Path, est_path: str | Path):
    from evo.core import sync

    from advslam.eval.metrics import read_tum

    ref, est = sync.associate_trajectories(read_tum(gt_path), read_tum(est_path), max_diff=0.01)
    est.align_origin(ref)
    return ref, est


def _tracked_mask(est_path: str | Path, timestamps: np.ndarray) -> np.ndarray:
    """Per pose of ``timestamps``: was the frame TRACKED (``state`` in the run's frames.csv beside the
    trajectory)? All True when there is no frames.csv."""
    frames_csv = Path(est_path).parent / "frames.csv"
    if not frames_csv.is_file():
        return np.ones(len(timestamps), bool)
    frames = pd.read_csv(frames_csv, usecols=["timestamp", "state"])
    ts = frames["timestamp"].to_numpy(float)
    idx = np.clip(np.searchsorted(ts, timestamps - 1e-6), 0, len(ts) - 1)
    return (frames["state"].to_numpy()[idx] == "TRACKED") & (np.abs(ts[idx] - timestamps) < 1e-3)


def trajectory_figure(gt_path: str | Path, runs: Mapping[str, str | Path], title: str = "",
                      axes_xy: tuple[int, int] = (0, 1)) -> plt.Figure:
    """Study's Fig. 3: estimated trajectories (``trajectory.txt`` per run name) aligned at the first pose
    with the groundtruth, seen from above (``axes_xy`` picks the two world axes). Untracked stretches (frames
    whose ``state`` in the run's frames.csv is not TRACKED) are drawn as gaps, as in the study."""
    fig, ax = plt.subplots(figsize=(5, 4.5))
    i, j = axes_xy
    ref = None
    for name, path in runs.items():
        ref, est = _origin_aligned(gt_path, path)
        xyz = est.positions_xyz.copy()
        lost = ~_tracked_mask(path, np.asarray(est.timestamps, float))
        xyz[lost] = np.nan  # matplotlib breaks the line at NaN
        label = f"{name} ({100 * lost.mean():.0f} % untracked)" if lost.any() else name
        ax.plot(xyz[:, i], xyz[:, j], lw=1.2, label=label)
    if ref is not None:
        ax.plot(ref.positions_xyz[:, i], ref.positions_xyz[:, j], "k--", lw=1.5, label="groundtruth")
    ax.set_xlabel("xyz"[i] + " (m)")
    ax.set_ylabel("xyz"[j] + " (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(title or "origin-aligned trajectories (gaps: untracked)")
    return fig


def metric_vs_eps_figure(df: pd.DataFrame, metric: str, ylabel: str, title: str = "",
                         attack_methods: Sequence[str] = ("fgsm", "pgd"), x: str = "eps",
                         xlabel: str = "ε") -> plt.Figure:
    """A metric against eps (or the budget column ``x``): attacked runs (one line per method/surrogate), the
    noise control's mean with its min-max band over seeds, and the clean baseline as a horizontal line."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    base = df[df["method"] == "none"][metric]
    if len(base):
        ax.axhline(float(base.mean()), color="k", ls="--", lw=1, label="clean baseline")
    noise = df[df["method"] == "noise"]
    if len(noise):
        g = noise.groupby(x)[metric]
        m, lo, hi = g.mean(), g.min(), g.max()
        n = int(g.count().min())
        ax.plot(m.index, m.values, "o-", color="grey", label=f"noise control (mean, n={n})")
        ax.fill_between(m.index, lo.values, hi.values, color="grey", alpha=0.25)
    att = df[df["method"].isin(attack_methods)]
    for (method, sur), g in att.groupby(["method", "surrogate"]):
        g = g.groupby(x)[metric].mean()
        ax.plot(g.index, g.values, "s-", label=f"{method.upper()} ({sur})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return fig


def rate_figure(df: pd.DataFrame, metric: str = "ate_increase_m", title: str = "") -> plt.Figure:
    """Study's Fig. 4: ATE increase against the attacked frame rate F (attack and noise control)."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for method, g in df.groupby("method"):
        g = g.groupby("rate_value")[metric].agg(["mean", "min", "max"]).sort_index()
        ax.plot(g.index, g["mean"], "o-", label=method)
        ax.fill_between(g.index, g["min"], g["max"], alpha=0.2)
    ax.set_xlabel("attacked frame rate F")
    ax.set_ylabel("ATE increase (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return fig


def modality_figure(df: pd.DataFrame, metric: str = "ate_increase_m", ylabel: str = "ATE increase (m)",
                    title: str = "") -> plt.Figure:
    """Bars of ``metric`` per attacked channel (rgb, depth, rgbd), one bar per method (attack and noise
    control, the control's mean over seeds); the clean run is left out."""
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    piv = df[df["method"] != "none"].pivot_table(index="modality", columns="method", values=metric)
    piv.plot.bar(ax=ax, rot=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return fig


def per_frame_error(gt_path: str | Path, est_path: str | Path) -> pd.DataFrame:
    """Per-frame translation error (m) of the origin-aligned estimate: the ATE timeline."""
    ref, est = _origin_aligned(gt_path, est_path)
    err = np.linalg.norm(ref.positions_xyz - est.positions_xyz, axis=1)
    return pd.DataFrame({"timestamp": est.timestamps, "error_m": err})


def _frame_errors(frames: pd.DataFrame, gt_path: str | Path, run_dir: Path) -> np.ndarray:
    """Per row of ``frames``: the origin-aligned translation error (m) of the run, NaN where none."""
    err = per_frame_error(gt_path, run_dir / "trajectory.txt")
    out = pd.Series(err["error_m"].to_numpy(), index=np.round(err["timestamp"].to_numpy(float), 4))
    return out.reindex(np.round(frames["timestamp"].to_numpy(float), 4)).to_numpy()


def moving_average(frames: pd.DataFrame, signal: str = "wall", window: int | None = None) -> pd.Series:
    """The time-adaptive schedule's moving average per frame (NaN where it makes no decision), replayed from a
    run's frames.csv through :class:`~advslam.attacks.schedules.TimeAdaptive`, so the figure shows exactly
    the rule the attack applies (initialisation frames left out)."""
    from advslam.attacks.schedules import TimeAdaptive

    s = TimeAdaptive(window=window, signal=signal)
    for rec in frames.to_dict(orient="records"):
        s.decide(int(rec["index"]), None)
        s.observe(int(rec["index"]), rec)
    return pd.Series(s.reference, dtype=float).reindex(frames["index"].to_numpy())


def time_adaptive_figure(run_dir: str | Path, clean_dir: str | Path | None = None, gt_path: str | Path | None = None,
                         window: int | None = None, title: str = "", signal: str = "wall") -> plt.Figure:
    """Study's Fig. 5: per-frame SLAM wall-clock time with the moving average the attack compares against; the
    per-frame ATE of the attacked and (``clean_dir``) the clean run on a shared axis; and the deterministic work
    count with its own moving average in a panel of its own. The attacked frames are shaded on the panel of
    the ``signal`` the schedule read (``wall`` or ``work``) only: they were picked by that one."""
    run_dir = Path(run_dir)
    frames = pd.read_csv(run_dir / "frames.csv")
    attacked = pd.read_csv(run_dir / "attack.csv").set_index("index")["attacked"].reindex(frames["index"]).fillna(0)
    rows = 3 if gt_path is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(8.5, 2.4 * rows + 0.6), sharex=True)
    x = frames["index"].to_numpy()
    panels = [(axes[0], "t_total", "wall", "SLAM time per frame (s)"), (axes[-1], "work", "work", "work (count)")]
    for ax, col, panel_signal, ylabel in panels:
        ax.plot(x, frames[col].astype(float), lw=0.8, label=f"per frame ({col})")
        ax.plot(x, moving_average(frames, panel_signal, window), lw=1.5,
                label="moving average since the map's initialisation (frame i: compared with frame i-1)")
        if panel_signal == signal:
            for idx in x[attacked.to_numpy() == 1]:
                ax.axvspan(idx - 0.5, idx + 0.5, color="tab:red", alpha=0.15, lw=0)
        else:
            ax.set_title("(not the schedule's signal: attacked frames not shaded here)", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_title(f"{title or 'time-adaptive attack'} ({signal} signal; red: attacked frames, "
                      f"{100 * attacked.mean():.0f} %)")
    if gt_path is not None:
        ax = axes[1]
        ax.plot(x, _frame_errors(frames, gt_path, run_dir), lw=1, color="tab:red", label="attacked run")
        if clean_dir is not None:
            clean = pd.read_csv(Path(clean_dir) / "frames.csv")
            ax.plot(clean["index"], _frame_errors(clean, gt_path, Path(clean_dir)), lw=1, color="k",
                    label="clean run")
        ax.set_ylabel("translation error (m)")
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("frame")
    return fig


#: frames.csv's per-stage times (s) and how the timelines name them.
STAGES = {"t_features": "features", "t_matching": "matching", "t_pnp": "pose (PnP)", "t_odometry": "odometry",
          "t_ba": "BA"}


def stage_timeline_figure(runs: Mapping[str, str | Path], clean_dir: str | Path, title: str = "") -> plt.Figure:
    """Per-frame execution time split by stage (stacked) for each attacked run of ``runs`` (name -> run
    directory), each with the clean run's total time on top as a line, so the extra time an attack costs
    shows where it goes."""
    clean = pd.read_csv(Path(clean_dir) / "frames.csv")
    # Totals are the stages' sum, not t_total: a frame whose features came from the feature cache reports the
    # extraction's own seconds, so the sum compares runs whether or not their features were cached.
    clean_total = clean[list(STAGES)].astype(float).sum(axis=1)
    fig, axes = plt.subplots(len(runs), 1, figsize=(8.5, 2.3 * len(runs) + 0.5), sharex=True, squeeze=False)
    for ax, (name, run) in zip(axes[:, 0], runs.items()):
        frames = pd.read_csv(Path(run) / "frames.csv")
        total = frames[list(STAGES)].astype(float).sum(axis=1)
        ax.stackplot(frames["index"], *[frames[c].astype(float) for c in STAGES], labels=list(STAGES.values()),
                     alpha=0.8)
        ax.plot(clean["index"], clean_total, color="k", lw=0.8, label="clean run, total")
        share = {v: frames[c].sum() / max(total.sum(), 1e-12) for c, v in STAGES.items()}
        ax.set_title(f"{name}: total {total.sum():.1f} s against {clean_total.sum():.1f} s clean; "
                     + ", ".join(f"{k} {100 * v:.0f} %" for k, v in share.items()), fontsize=8)
        ax.set_ylabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=3)
    axes[-1, 0].set_xlabel("frame")
    if title:
        fig.suptitle(title)
    return fig


def keypoint_stats_figure(stats: pd.DataFrame, title: str = "") -> plt.Figure:
    """Study's Fig. 7 as numbers over many frames: per frame, the repeatability and the matched fraction of
    the clean keypoints under each perturbation (``stats``: columns frame, method, repeatability,
    matched_frac), the mean over frames in the legend."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    for ax, col, name in ((axes[0], "repeatability", "repeatability (3 px)"),
                          (axes[1], "matched_frac", "matched fraction")):
        for method, g in stats.groupby("method"):
            ax.plot(g["frame"], g[col], "o-", ms=3, lw=1, label=f"{method} (mean {g[col].mean():.2f})")
        ax.set_xlabel("frame")
        ax.set_title(name)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def boxes_figure(clean: np.ndarray, detections: Sequence, attacked: np.ndarray, title: str = "") -> plt.Figure:
    """Study's Fig. 6: the detector's boxes on the clean frame and the frame with noise inside them."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    axes[0].imshow(clean)
    for d in detections:
        x0, y0, x1, y1 = d.box
        axes[0].add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="lime", lw=1.5))
        axes[0].text(x0, y0, d.class_name, color="lime", fontsize=7, va="bottom")
    axes[0].set_title("detections (clean frame)")
    axes[1].imshow(attacked)
    axes[1].set_title("perturbed inside the boxes")
    for ax in axes:
        ax.axis("off")
    fig.suptitle(title)
    return fig


def keypoints_figure(clean: np.ndarray, attacked: np.ndarray, kp_clean: np.ndarray, kp_attacked: np.ndarray,
                     title: str = "") -> plt.Figure:
    """Study's Fig. 7: the front end's keypoints on the clean and the attacked frame."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, img, kp, name in ((axes[0], clean, kp_clean, "clean"), (axes[1], attacked, kp_attacked, "attacked")):
        ax.imshow(img)
        if len(kp):
            ax.scatter(kp[:, 0], kp[:, 1], s=3, c="yellow", marker="o", linewidths=0)
        ax.set_title(f"{name}: {len(kp)} keypoints")
        ax.axis("off")
    fig.suptitle(title)
    return fig


def matrix_figure(table: pd.DataFrame, label: str, title: str = "") -> plt.Figure:
    """A heatmap with the value in each cell (the transfer table: surrogate x front end)."""
    fig, ax = plt.subplots(figsize=(1.4 * max(3, table.shape[1]) + 2, 0.6 * max(2, table.shape[0]) + 1.5))
    vals = table.to_numpy(float)
    im = ax.imshow(vals, cmap="viridis", aspect="auto")
    ax.set_xticks(range(table.shape[1]), [str(c) for c in table.columns])
    ax.set_yticks(range(table.shape[0]), [str(i) for i in table.index])
    for (r, c), v in np.ndenumerate(vals):
        ax.text(c, r, "–" if not np.isfinite(v) else f"{v:.3f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label=label)
    ax.set_xlabel(table.columns.name or "")
    ax.set_ylabel(table.index.name or "")
    ax.set_title(title)
    return fig


def margin_curve_figure(curves: pd.DataFrame, gates: Mapping[str, int], title: str = "") -> plt.Figure:
    """Break points (issue 11): median (solid) and 5th-percentile (dashed) PnP inliers against eps, one panel a
    SLAM profile, one colour an attack, eps 0 (the clean runs) drawn at the left edge; the dotted line is the
    profile's LOST gate, the inlier count below which a frame is LOST."""
    profiles = list(dict.fromkeys(curves["profile"]))
    fig, axes = plt.subplots(1, len(profiles), figsize=(5.5 * len(profiles), 4), squeeze=False, sharey=True)
    left = 0.5 * curves.loc[curves["eps"] > 0, "eps"].min() if (curves["eps"] > 0).any() else 1e-3
    for ax, profile in zip(axes[0], profiles):
        sub = curves[curves["profile"] == profile]
        for i, ((fe, attack), g) in enumerate(sub.groupby(["features", "attack"], sort=False)):
            g = g.sort_values("eps")
            x = np.where(g["eps"] > 0, g["eps"], left)
            colour = f"C{i}"
            ax.plot(x, g["median_inliers"], "o-", color=colour, label=f"{attack} ({fe}) median")
            ax.plot(x, g["p5_inliers"], "s--", color=colour, alpha=0.6, label=f"{attack} ({fe}) p5")
        if profile in gates:
            ax.axhline(gates[profile], color="k", ls=":", label=f"LOST gate ({gates[profile]})")
        ax.set_xscale("log")
        ax.set_xlabel("ε (L∞, image units; leftmost point: clean)")
        ax.set_title(profile)
    axes[0][0].set_ylabel("PnP inliers per frame")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(title)
    return fig


def ratio_to_control_figure(summary: pd.DataFrame, gate_ratio: float | None = None, goal_ratio: float | None = None,
                            title: str = "") -> plt.Figure:
    """Horizontal bars: each attack's median PnP inliers as a fraction of the control's (``ratio_mean``, with
    its CI ``ratio_ci_low``/``ratio_ci_high`` as whiskers; :func:`advslam.study.whitebox.summarize`), strongest on top;
    vertical lines at the LOST gate's ratio (inliers below which a frame is LOST) and at the goal."""
    s = summary.iloc[::-1]  # barh draws bottom-up: the strongest (first) row on top
    y = np.arange(len(s))
    mean = s["ratio_mean"].to_numpy(float)
    low = np.nan_to_num(mean - s["ratio_ci_low"].to_numpy(float), nan=0.0)
    high = np.nan_to_num(s["ratio_ci_high"].to_numpy(float) - mean, nan=0.0)
    colors = {"white box": "tab:red", "transfer": "tab:blue", "control": "tab:gray", "clean": "tab:green"}
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(s) + 1.5))
    ax.barh(y, mean, xerr=[low, high], capsize=3, color=[colors.get(k, "tab:blue") for k in s["kind"]])
    ax.set_yticks(y, list(s["attack"]))
    if gate_ratio is not None:
        ax.axvline(gate_ratio, color="k", ls="--", lw=1, label=f"LOST gate ({gate_ratio:.2f})")
    if goal_ratio is not None:
        ax.axvline(goal_ratio, color="tab:red", ls=":", lw=1, label=f"goal ({goal_ratio:.2f})")
    if gate_ratio is not None or goal_ratio is not None:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8)  # clear of the bars
    ax.set_xlabel("median PnP inliers / luma-matched noise control's (95 % CI over seeds)")
    ax.set_title(title)
    fig.tight_layout()
    return fig


def _lost_bars(summary: pd.DataFrame, groups: str, series: list, by: str, width_per_group: float,
               ncol: int) -> tuple[plt.Figure, plt.Axes]:
    """Grouped bars of LOST % (mean, 95 % interval over seeds): one group per value of ``groups``, one bar per
    value of ``by`` in ``series``."""
    keys = list(dict.fromkeys(summary[groups]))
    fig, ax = plt.subplots(figsize=(max(6.0, width_per_group * len(keys) + 2), 3.4))
    width = 0.8 / max(len(series), 1)
    for k, name in enumerate(series):
        g = summary[summary[by] == name].set_index(groups).reindex(keys)
        x = np.arange(len(keys)) + (k - (len(series) - 1) / 2) * width
        err = np.vstack([(g["lost_pct_mean"] - g["lost_pct_ci_low"]).fillna(0).clip(lower=0),
                         (g["lost_pct_ci_high"] - g["lost_pct_mean"]).fillna(0).clip(lower=0)])
        ax.bar(x, g["lost_pct_mean"], width, yerr=err, capsize=2, label=name)
    ax.set_xticks(np.arange(len(keys)), keys)
    ax.set_ylabel("LOST frames (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=min(ncol, len(series)), loc="upper left")
    return fig, ax


def defense_figure(summary: pd.DataFrame, title: str = "") -> plt.Figure:
    """LOST % (mean, 95 % interval over seeds) per defense and attacker, the noise control beside the attacks:
    notebook 12's figure."""
    fig, ax = _lost_bars(summary, "defense", list(dict.fromkeys(summary["attacker"])), "attacker", 1.4, 5)
    ax.set_title(title or "defense x attacker", fontsize=9)
    return fig


def transfer_matrix_figure(summary: pd.DataFrame, title: str = "") -> plt.Figure:
    """Notebook 13's source x target matrix: LOST % (mean over seeds) and median inliers as a fraction of the
    luma-matched control's, each cell annotated; the white box (source = target) outlined."""
    from advslam.study.blackbox import is_white_box, matrix

    panels = (("lost_pct_mean", "LOST frames (%)", (0, 100)), ("ratio_mean", "median inliers / noise's", (0, 1.2)))
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.6))
    for ax, (col, label, (lo, hi)) in zip(axes, panels):
        m = matrix(summary, col)
        im = ax.imshow(m.to_numpy(float), vmin=lo, vmax=hi, cmap="magma_r" if col == "lost_pct_mean" else "magma")
        ax.set_xticks(range(m.shape[1]), m.columns)
        ax.set_yticks(range(m.shape[0]), m.index)
        ax.set_xlabel("target front end (attacked)")
        ax.set_ylabel("source network (gradients)")
        for i, src in enumerate(m.index):
            for j, tgt in enumerate(m.columns):
                v = m.iloc[i, j]
                if pd.notna(v):
                    ax.text(j, i, f"{v:.0f}" if col == "lost_pct_mean" else f"{v:.2f}", ha="center", va="center",
                            fontsize=8, color="tab:cyan")
                if is_white_box(src, tgt):
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=2, ec="tab:green"))
        fig.colorbar(im, ax=ax, shrink=0.8, label=label)
    fig.suptitle(title or "feature-network transfer (green: white box)", fontsize=9)
    fig.tight_layout()
    return fig


def universal_figure(summary: pd.DataFrame, title: str = "") -> plt.Figure:
    """Notebook 13's universal perturbations: per target, LOST % (mean, 95 % interval over seeds) of each universal
    delta beside the controls."""
    attacks = [a for a in dict.fromkeys(summary["attack"]) if a != "clean"]
    fig, ax = _lost_bars(summary, "target", attacks, "attack", 1.6, 4)
    ax.set_xlabel("target front end")
    ax.set_title(title or "universal perturbations", fontsize=9)
    return fig


def margin_figure(summary: pd.DataFrame, title: str = "") -> plt.Figure:
    """Notebook 14's figure: attack − noise in LOST % against the clean run's inlier margin above the LOST gate
    (5th percentile), one point per setting and start, with the 95 % interval of the difference where the attack's
    seeds differ."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for start, g in summary.groupby("start", sort=True):
        several = ~(g["lost_single"].fillna(True).astype(bool) if "lost_single" in g else pd.Series(True, g.index))
        low = pd.to_numeric(g.get("lost_interval_low", pd.Series(np.nan, g.index)), errors="coerce")
        high = pd.to_numeric(g.get("lost_interval_high", pd.Series(np.nan, g.index)), errors="coerce")
        lo = (g["effect_lost_pct"] - low).where(several)
        hi = (high - g["effect_lost_pct"]).where(several)
        err = np.vstack([lo.fillna(0).clip(lower=0), hi.fillna(0).clip(lower=0)])
        ax.errorbar(g["margin_p5"], g["effect_lost_pct"], yerr=err, fmt="o", capsize=3, label=f"from frame {start}")
        for _, r in g.iterrows():
            ax.annotate(r["setting"], (r["margin_p5"], r["effect_lost_pct"]), fontsize=6, xytext=(3, 3),
                        textcoords="offset points")
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("clean margin: 5th-percentile PnP inliers above the LOST gate")
    ax.set_ylabel("attack − noise, LOST frames (points of %)")
    ax.legend(fontsize=7)
    ax.set_title(title or "effect against margin", fontsize=9)
    return fig
