"""What the notebooks call: one :func:`setup` per notebook, grids of runs as DataFrames, scrapbook glue.

A notebook's set-up cell is ``ctx = study.setup(sequence, frames=..., ...)``: the sequence directory, its
short name and groundtruth, the resolved surrogate spec and where runs are cached, in one :class:`Study`.
``ctx.run(attacks)`` runs (or reuses) a dict of :class:`AttackConfig` on that sequence and adds the ATE
increase over the clean run; :func:`glue_runs` glues such a table under a scrap name with the standard
columns (:data:`GLUE_COLUMNS`), which ``advslam report`` (:mod:`advslam.report.build`) later pivots into the
study's tables. The scrap names and their columns are the contract between the notebooks and the report.
"""

from __future__ import annotations

import dataclasses
import fcntl
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from advslam.attacks.config import AttackConfig  # the notebooks' one import of it (re-exported)
from advslam.errors import ConfigError, DataError
from advslam.core.provenance import sha256_json

# Open3D greets every Jupyter kernel that imports it with its WebVisualizer banner (a print and two C++ log
# lines in the executed notebooks); nothing here uses the web visualizer.
os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")

__all__ = ["AttackConfig", "GLUE_COLUMNS", "Study", "setup", "run_grid", "ate_increase", "glue_runs",
           "glue_table", "glue_numbers", "records", "resolve_sequence", "resolve_surrogate", "resolve_detector",
           "sequence_name", "surrogate_name", "rate_values", "repeatability", "keypoint_stats", "trajectories"]

#: The study's sequences, in its tables' order.
STUDY_SEQUENCES = ("fr1_360", "fr1_desk", "fr1_desk2", "fr1_floor", "fr1_room")
#: The shared 150-frame head of fr1_xyz (offline runs).
XYZ_HEAD = "data/tum/rgbd_dataset_freiburg1_xyz_head150"
#: The real TUM heads shipped with the offline assets (ADVSLAM_SHARED), by the name notebooks use.
SHARED_HEADS = {"fr1_xyz_head150": XYZ_HEAD, "xyz_head": XYZ_HEAD,
                "fr1_rpy_head200": "data/tum/rgbd_dataset_freiburg1_rpy_head200"}
RANDOM_SURROGATE = "random:mobilenetv2_100"
#: What :func:`run_grid` takes from a run's ``metrics.json`` and from its attack summary (``run.json``).
METRICS = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "n_frames", "fps")
SUMMARY = ("attacked_frac", "median_inliers", "mean_grey_rel_eps", "mean_linf", "mean_psnr_db", "mean_depth_linf_m",
           "mean_depth_mean_abs_m", "mean_depth_budget_m", "mean_depth_linf_sigma")
#: The columns every run table is glued with (after the notebook's own leading columns).
GLUE_COLUMNS = ("run", "method", "eps", "seed", "surrogate", "features", "profile", "ate_mean_origin_m",
                "ate_rmse_se3_m", "untracked_pct", "attacked_frac", "median_inliers", "ate_increase_m", "code_version", "git_sha")
#: Columns glued for the report's provenance check but not shown in a notebook's body (its last cell has them).
PROVENANCE_COLUMNS = ("code_version", "git_sha", "out_dir")


# ---- names: sequences, surrogates, detectors ---------------------------------------------------------------

def resolve_sequence(spec: str, frames: int | None = None, data_dir: str | Path = "data") -> Path:
    """A sequence directory from a name: ``synthetic`` (rendered, ``frames`` long), ``fr1_xyz_head150`` or
    ``fr1_rpy_head200`` (the shared offline heads), a TUM short name (``fr1_desk``: ``data_dir``/its directory) or a path."""
    if spec == "synthetic":
        from advslam.data.synth import ensure_synthetic

        return ensure_synthetic(frames=int(frames or 300), seed=0)
    if spec in SHARED_HEADS:
        from advslam.core.paths import shared_dir

        root, rel = shared_dir(), SHARED_HEADS[spec]
        if root is None or not (root / rel).is_dir():
            raise DataError(f"sequence {spec!r} needs the offline assets: set ADVSLAM_SHARED to the directory "
                            f"holding {rel}")
        return root / rel
    from advslam.data.download import TUM_SEQUENCES

    if spec in TUM_SEQUENCES:
        path = Path(data_dir) / TUM_SEQUENCES[spec][1]
        if not (path / "rgb.txt").is_file():
            raise DataError(f"{path} not found: fetch it with `advslam download {spec} --to {data_dir}` "
                            "(or `advslam batch ... --download`)")
        return path
    path = Path(spec)
    if not (path / "rgb.txt").is_file():
        raise DataError(f"sequence {spec!r} is neither synthetic, a shared head ({', '.join(SHARED_HEADS)}), "
                        "a TUM name nor a directory with rgb.txt")
    return path


def sequence_name(spec: str) -> str:
    """The short name tables use (``fr1_desk``, ``synthetic``, ...)."""
    if "/" not in spec:
        return spec
    path = Path(spec)
    if path.parent.name == "synth" or (path / "synth.json").is_file():  # ensure_synthetic's cache layout
        return "synthetic"
    return path.name.replace("rgbd_dataset_freiburg", "fr")


def resolve_surrogate(spec: str) -> str:
    """``default`` = the real pretrained MobileNetV2 (TFLite), ``random`` = the same net, random weights
    (control); anything else is a surrogate spec as is."""
    if spec == "default":
        from advslam.attacks.surrogates import default_surrogate

        return default_surrogate()
    if spec == "random":
        return RANDOM_SURROGATE
    return spec


def surrogate_name(spec: str | None) -> str:
    """A short table name of a surrogate spec (``tflite:mobilenet_v2_1.0_224_quant``)."""
    if not spec:
        return "-"
    kind, _, rest = spec.partition(":")
    return f"{kind}:{Path(rest).stem}" if "/" in rest else spec


def resolve_detector(spec: str, sequence: str) -> str:
    """``auto`` = the oracle (true boxes) on the synthetic sequence, else the shared assets' Yolo-Fastest;
    anything else is a detector spec as is."""
    if spec != "auto":
        return spec
    if sequence_name(sequence) == "synthetic":
        return "oracle"
    from advslam.detect.download import offline_alternative
    from advslam.core.paths import shared_dir

    if shared_dir() is None:
        raise DataError(f"detector 'auto' on {sequence!r} needs the shared Yolo-Fastest: set ADVSLAM_SHARED, or "
                        "give a detector spec (darknet:CFG:WEIGHTS, onnx:PATH; `advslam download-model yolov4`)")
    return offline_alternative()


# ---- runs ---------------------------------------------------------------------------------------------------

@contextmanager
def _locked(path: Path):
    # fcntl.flock: two batch workers asking for the same run (e.g. one baseline shared by several
    # notebooks) must not both write it; the second waits and then finds it finished.
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def run_dir(runs_dir: str | Path, seq_dir: str | Path, attack: AttackConfig, features: str,
            frames: int | None, slam_overrides: dict | None = None) -> Path:
    """Where a run lives: by sequence, front end and length, then label plus a hash of the whole config
    (the label leaves out e.g. the surrogate) and of any SLAM overrides (a RANSAC seed, a profile)."""
    cfg = dataclasses.asdict(attack)
    tag = sha256_json({**cfg, "slam": slam_overrides} if slam_overrides else cfg)[:8]
    return Path(runs_dir) / Path(seq_dir).name / f"{features}-n{frames or 'all'}" / f"{attack.label}-{tag}"


def profile_overrides(profile: str) -> dict | None:
    """The SLAM overrides that select ``profile``: none for the default one, so its runs keep the key (and the
    run directory) every other notebook's default runs have."""
    from advslam.slam.config import SlamConfig

    return None if profile == SlamConfig().profile else {"profile": profile}


def run_provenance(res) -> dict:
    """Which code made a finished run (an :class:`advslam.study.experiment.RunResult`, perhaps from the cache): its
    code version and commit, as its ``run.json`` records them; what `advslam report --check` compares."""
    return {"code_version": res.run.get("params", {}).get("code_version"),
            "git_sha": res.run.get("provenance", {}).get("git_sha")}


def run_grid(seq_dir: str | Path, attacks: Mapping[str, AttackConfig], runs_dir: str | Path, *,
             features: str = "xfeat", max_frames: int | None = None, slam_overrides: dict | None = None,
             progress: bool = False, device: str = "cpu") -> pd.DataFrame:
    """Run (or reuse) every named :class:`AttackConfig` on one sequence, gradients on ``device``; one row per
    run with its parameters, SLAM metrics and attack summary."""
    from advslam.study.experiment import run_experiment
    from advslam.slam.config import SlamConfig

    rows = []
    for name, attack in attacks.items():
        out = run_dir(runs_dir, seq_dir, attack, features, max_frames, slam_overrides)
        with _locked(out.parent / f".{out.name}.lock"):
            res = run_experiment(seq_dir, attack, out, features=features, max_frames=max_frames,
                                 slam_overrides=slam_overrides, progress=progress, device=device)
        a = attack
        row = {"run": name, "sequence": sequence_name(str(seq_dir)), "label": a.label, "method": a.method,
               "eps": 0.0 if a.method == "none" else a.eps, "seed": a.seed, "schedule": a.schedule,
               "rate": a.rate, "targeted": a.targeted, "modality": a.modality, "depth_sigma": a.depth_sigma,
               "surrogate": surrogate_name(a.surrogate), "features": features,
               "profile": (slam_overrides or {}).get("profile", SlamConfig().profile),
               "slam_seed": (slam_overrides or {}).get("seed", SlamConfig().seed)}
        row.update({k: res.metrics.get(k) for k in METRICS})
        row.update({k: res.run.get("summary", {}).get(k) for k in SUMMARY})
        row.update(run_provenance(res))
        row["out_dir"] = str(res.out_dir)
        rows.append(row)
    return pd.DataFrame(rows)


def ate_increase(df: pd.DataFrame) -> pd.Series:
    """Each run's origin-aligned ATE minus the clean run's (the grid's ``method == "none"`` row)."""
    clean = df.loc[df["method"] == "none", "ate_mean_origin_m"]
    if clean.empty:
        raise DataError("the run grid has no clean baseline (AttackConfig()) to measure the ATE increase from")
    return df["ate_mean_origin_m"] - clean.iloc[0]


def rate_values(rates: Iterable[Any]) -> list[float | None]:
    """Each attack rate as the number F (``"1/3"`` -> 0.333...), None where a run has no rate."""
    from advslam.attacks.schedules import parse_rate

    return [1.0 / parse_rate(r) if isinstance(r, str) else None for r in rates]


def trajectories(df: pd.DataFrame) -> dict[str, Path]:
    """Run name -> its ``trajectory.txt``, for :func:`advslam.report.figures.trajectory_figure`."""
    return {r.run: Path(r.out_dir) / "trajectory.txt" for r in df.itertuples()}


def repeatability(kp0: np.ndarray, kp1: np.ndarray, radius: float = 3.0) -> float:
    """Share of the keypoints ``kp0`` (N x 2, pixels) with a keypoint of ``kp1`` within ``radius`` pixels."""
    from scipy.spatial import cKDTree

    if len(kp0) == 0 or len(kp1) == 0:
        return 0.0
    d, _ = cKDTree(kp1).query(kp0, k=1)
    return float(np.mean(d <= radius))


def keypoint_stats(clean, attacked, radius: float = 3.0) -> dict:
    """How the front end's keypoints survive a perturbation (``clean``/``attacked``: the extractor's
    :class:`~advslam.slam.features.Features` of one frame): counts, :func:`repeatability` and the matched
    fraction = share of clean keypoints whose descriptor match (the SLAM's matcher) on the attacked frame lies
    within ``radius`` pixels, i.e. is still a correct correspondence."""
    from advslam.slam.matching import match_descriptors

    n = len(clean.keypoints)
    i0, i1 = match_descriptors(clean.descriptors, attacked.descriptors) if n and len(attacked.keypoints) else ([], [])
    good = np.linalg.norm(clean.keypoints[i0] - attacked.keypoints[i1], axis=1) <= radius if len(i0) else []
    return {"n_clean": n, "n_attacked": len(attacked.keypoints),
            "repeatability": repeatability(clean.keypoints, attacked.keypoints, radius),
            "matched_frac": float(np.sum(good) / n) if n else 0.0}


@dataclasses.dataclass(frozen=True)
class Study:
    """One notebook's sequence and settings (see :func:`setup`)."""

    sequence: str  #: the spec as given (``synthetic``, ``fr1_desk``, a path)
    seq_name: str  #: its short table name
    seq_dir: Path
    gt_path: Path
    frames: int | None
    surrogate: str | None  #: the resolved surrogate spec (None if the notebook named none)
    features: str | None
    runs_dir: str | Path | None
    device: str = "cpu"  #: where surrogate gradients are computed (``auto``: a CUDA GPU when there is one)
    #: Every run :meth:`run` returned (its out_dir, code version and commit), for :meth:`glue_provenance`.
    runs: list[dict] = dataclasses.field(default_factory=list, compare=False, repr=False)

    def run(self, attacks: Mapping[str, AttackConfig], features: str | None = None,
            slam_overrides: dict | None = None) -> pd.DataFrame:
        """:func:`run_grid` on this sequence (front end ``features``, default the notebook's; SLAM options
        ``slam_overrides``, e.g. ``{"seed": 3}`` for another RANSAC seed), with the ``ate_increase_m`` column."""
        if self.runs_dir is None:
            raise DataError("study.setup(...) was given no runs_dir, so runs have nowhere to be cached")
        df = run_grid(self.seq_dir, attacks, self.runs_dir, features=features or self.features or "xfeat",
                      max_frames=self.frames, slam_overrides=slam_overrides, device=self.device)
        df["ate_increase_m"] = ate_increase(df)
        self.runs.extend({k: r[k] for k in ("run", "out_dir", "code_version", "git_sha")}
                         for r in df.to_dict(orient="records"))
        return df

    def clean_spread(self, seeds: Iterable[int], features: str | None = None) -> pd.DataFrame:
        """The clean run once per SLAM (RANSAC) seed: the run-to-run spread any attack must stand out from.
        The default seed is the grid's own baseline (same run directory, not run twice)."""
        from advslam.slam.config import SlamConfig

        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ConfigError("clean_spread: give at least one RANSAC seed")
        default = SlamConfig().seed
        return pd.concat([self.run({f"clean s{s}": AttackConfig()}, features, None if s == default else {"seed": s})
                          for s in seeds], ignore_index=True)

    def bank(self, resolution: str = "native"):
        """The perturbation bank of this notebook's surrogate at ``resolution``, on its device (a figure's
        perturbation comes from the same cached entries as the runs')."""
        from advslam.attacks.bank import PerturbationBank
        from advslam.attacks.surrogates import check_device, load_surrogate

        if self.surrogate is None:
            raise ConfigError("study.setup(...) was given no surrogate, so there is no bank to draw from")
        device = str(check_device(self.device))
        return PerturbationBank(load_surrogate(self.surrogate, resolution=resolution, device=device), device=device)

    def glue_provenance(self) -> dict:
        """Glue the ``provenance`` scrap: this kernel's commit and code version and those of every run
        :meth:`run` returned, what ``advslam report --check`` verifies."""
        import scrapbook as sb

        from advslam.report.check import PROVENANCE_SCRAP

        prov = {**self._kernel(), "runs": records(pd.DataFrame(self.runs)) if self.runs else []}
        sb.glue(PROVENANCE_SCRAP, prov)
        return prov

    @staticmethod
    def _kernel() -> dict:
        """This kernel's commit and code version."""
        from advslam.core.provenance import git_sha
        from advslam.core.runkey import code_version

        return {"git_sha": git_sha(), "code_version": code_version()}

    def conclude(self, notebook: str, tables: Mapping[str, pd.DataFrame] | None = None,
                 sentences: Iterable[str] = ()) -> Any:
        """The closing cell: what this run shows, in sentences built from the glued numbers (``sentences``
        given by the notebook, then the findings of its run ``tables``, scrap name -> DataFrame, by the report's
        own rule, :mod:`advslam.report.findings`); glues them as ``conclusion`` with the ``provenance`` scrap."""
        import scrapbook as sb
        from IPython.display import Markdown

        from advslam.report.findings import findings

        results = {"jobs": {notebook: {"notebook": notebook, "parameters": {"sequence": self.seq_name},
                                       "scraps": {k: records(v) for k, v in (tables or {}).items()}}}}
        lines = [*sentences, *(f.sentence for f in findings(results))]
        prov = self.glue_provenance()
        sb.glue("conclusion", lines)
        return Markdown("**What this run shows.**\n\n" + "\n".join(f"- {x}" for x in lines) +
                        f"\n\n_Code version `{prov['code_version']}`; each run's provenance in the last cell._")

    def provenance(self) -> pd.DataFrame:
        """What the notebook's collapsed last cell shows: this kernel's commit and code version, then every run
        :meth:`run` returned with its own and its directory (the ``provenance`` scrap, as a table)."""
        kernel = {"run": "(this notebook)", **self._kernel(), "out_dir": ""}
        return pd.DataFrame([kernel, *self.runs]).drop_duplicates("out_dir", keep="first")

    def __str__(self) -> str:
        sur = f", surrogate {surrogate_name(self.surrogate)}" if self.surrogate else ""
        return f"{self.seq_name}: {self.frames or 'all'} frames from {self.seq_dir}{sur}"

    def _repr_markdown_(self) -> str:  # what the set-up cell shows
        return f"`{self}`"


def setup(sequence: str, *, frames: int | None = None, data_dir: str | Path = "data", surrogate: str | None = None,
          features: str | None = None, runs_dir: str | Path | None = None, device: str = "cpu") -> Study:
    """A notebook's set-up: resolve ``sequence`` (see :func:`resolve_sequence`) and ``surrogate`` (see
    :func:`resolve_surrogate`; None for none), keep the front end, run cache and gradient ``device`` (``cpu``,
    ``cuda``, ``auto``) for :meth:`Study.run`, and show tables with 4 significant digits."""
    pd.set_option("display.precision", 4)
    seq_dir = resolve_sequence(sequence, frames=frames, data_dir=data_dir)
    return Study(sequence=sequence, seq_name=sequence_name(sequence), seq_dir=seq_dir,
                 gt_path=seq_dir / "groundtruth.txt", frames=frames,
                 surrogate=resolve_surrogate(surrogate) if surrogate is not None else None,
                 features=features, runs_dir=runs_dir, device=device)


# ---- scrapbook glue -----------------------------------------------------------------------------------------

def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None  # JSON has no NaN/inf; None reads back as missing
    if hasattr(v, "item"):  # numpy scalars
        return _jsonable(v.item())
    return v


def records(df: pd.DataFrame, columns: Iterable[str] | None = None) -> list[dict]:
    """A DataFrame as JSON-safe records (numpy scalars unwrapped, NaN -> None)."""
    sub = df[list(columns)] if columns is not None else df
    return [{k: _jsonable(v) for k, v in r.items()} for r in sub.to_dict(orient="records")]


def reader_view(df: pd.DataFrame) -> pd.DataFrame:
    """The columns a reader needs of a glued table: without :data:`PROVENANCE_COLUMNS` (the notebook's last
    cell has them) and without columns empty on every row."""
    shown = df.drop(columns=[c for c in PROVENANCE_COLUMNS if c in df.columns])
    return shown.loc[:, shown.notna().any(axis=0)] if len(shown) else shown


def glue_table(name: str, df: pd.DataFrame, columns: Iterable[str] | None = None) -> pd.DataFrame:
    """Glue a table (as records, every column) into the executed notebook and return its reader view."""
    import scrapbook as sb

    sb.glue(name, records(df, columns))
    return reader_view(df if columns is None else df[list(columns)])


def glue_runs(name: str, df: pd.DataFrame, lead: Sequence[str] = ("sequence",)) -> pd.DataFrame:
    """Glue a run table under ``name``: the ``lead`` columns, then :data:`GLUE_COLUMNS`."""
    return glue_table(name, df, [*lead, *GLUE_COLUMNS])


def glue_numbers(**numbers: Any) -> dict:
    """Glue scalars, each under its own name; returns them (JSON-safe) for display. A None (not measured, e.g.
    a verdict that needs two seeds) is returned but not glued: scrapbook stores no null, and an absent scrap
    says the same to the report."""
    import scrapbook as sb

    out = {k: _jsonable(v) for k, v in numbers.items()}
    for k, v in out.items():
        if v is not None:
            sb.glue(k, v)
    return out
