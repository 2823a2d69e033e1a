"""What the notebooks call (sequences by name, grids of runs as DataFrames, scrapbook glue) and
``advslam report``: the study's Tables 1-3 and the transfer table from a batch's ``results.json``.

Notebooks glue their tables as lists of records under fixed scrap names, one row per run, each with its
``sequence``: ``all_frames`` (02), ``rate`` (03), ``targeted`` (07), ``depth`` (08), ``transfer`` (09) and
``detection_stats`` (05, one mapping). The report concatenates a scrap over every job and pivots it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import logging
import math
import shutil
from collections.abc import Iterable, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pandas as pd

from advslam.errors import ConfigError, DataError
from advslam.provenance import atomic_write_text, provenance, sequence_checksum, sha256_json

logger = logging.getLogger(__name__)

#: The study's sequences, in its tables' order.
STUDY_SEQUENCES = ("fr1_360", "fr1_desk", "fr1_desk2", "fr1_floor", "fr1_room")
#: The shared 150-frame head of fr1_xyz (offline runs).
XYZ_HEAD = "data/tum/rgbd_dataset_freiburg1_xyz_head150"
RANDOM_SURROGATE = "random:mobilenetv2_100"
METRICS = ("ate_mean_origin_m", "ate_rmse_se3_m", "rpe_trans_rmse_m", "untracked_pct", "n_frames", "fps")
SUMMARY = ("attacked_frac", "median_inliers", "mean_grey_change", "mean_linf", "mean_psnr_db")


# ---- notebook helpers ------------------------------------------------------------------------------------

def resolve_sequence(spec: str, frames: int | None = None, data_dir: str | Path = "data") -> Path:
    """A sequence directory from a name: ``synthetic`` (rendered, ``frames`` long), ``fr1_xyz_head150``
    (the shared offline head), a TUM short name (``fr1_desk``: ``data_dir``/its directory) or a path."""
    if spec == "synthetic":
        from advslam.data.synth import ensure_synthetic

        return ensure_synthetic(frames=int(frames or 300), seed=0)
    if spec in ("fr1_xyz_head150", "xyz_head"):
        from advslam.paths import shared_dir

        root = shared_dir()
        if root is None or not (root / XYZ_HEAD).is_dir():
            raise DataError(f"sequence {spec!r} needs the offline assets: set ADVSLAM_SHARED to the directory "
                            f"holding {XYZ_HEAD}")
        return root / XYZ_HEAD
    from advslam.data.download import TUM_SEQUENCES

    if spec in TUM_SEQUENCES:
        path = Path(data_dir) / TUM_SEQUENCES[spec][1]
        if not (path / "rgb.txt").is_file():
            raise DataError(f"{path} not found: fetch it with `advslam download {spec} --to {data_dir}` "
                            "(or `advslam batch ... --download`)")
        return path
    path = Path(spec)
    if not (path / "rgb.txt").is_file():
        raise DataError(f"sequence {spec!r} is neither synthetic, fr1_xyz_head150, a TUM name nor a "
                        "directory with rgb.txt")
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
        from advslam.demo import default_surrogate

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


def run_dir(runs_dir: str | Path, seq_dir: str | Path, attack, features: str, frames: int | None) -> Path:
    """Where a run lives: by sequence, front end and length, then label plus a hash of the whole config
    (the label leaves out e.g. the surrogate)."""
    tag = sha256_json(dataclasses.asdict(attack))[:8]
    return Path(runs_dir) / Path(seq_dir).name / f"{features}-n{frames or 'all'}" / f"{attack.label}-{tag}"


def run_grid(seq_dir: str | Path, attacks: Mapping[str, Any], runs_dir: str | Path, *,
             features: str = "xfeat", max_frames: int | None = None, slam_overrides: dict | None = None,
             progress: bool = False) -> pd.DataFrame:
    """Run (or reuse) every named :class:`AttackConfig` on one sequence; one row per run with its
    parameters, SLAM metrics and attack summary."""
    from advslam.experiment import run_experiment

    rows = []
    for name, attack in attacks.items():
        out = run_dir(runs_dir, seq_dir, attack, features, max_frames)
        with _locked(out.parent / f".{out.name}.lock"):
            res = run_experiment(seq_dir, attack, out, features=features, max_frames=max_frames,
                                 slam_overrides=slam_overrides, progress=progress)
        a = attack
        row = {"run": name, "sequence": sequence_name(str(seq_dir)), "label": a.label, "method": a.method,
               "eps": 0.0 if a.method == "none" else a.eps, "seed": a.seed, "schedule": a.schedule,
               "rate": a.rate, "targeted": a.targeted, "modality": a.modality,
               "surrogate": surrogate_name(a.surrogate), "features": features}
        row.update({k: res.metrics.get(k) for k in METRICS})
        row.update({k: res.run.get("summary", {}).get(k) for k in SUMMARY})
        row["out_dir"] = str(res.out_dir)
        rows.append(row)
    return pd.DataFrame(rows)


def controls_summary(df: pd.DataFrame, by: Iterable[str] = ("eps",),
                     metrics: Iterable[str] = ("ate_mean_origin_m", "untracked_pct")) -> pd.DataFrame:
    """Mean, standard deviation and count over seeds of each group (the noise control's spread)."""
    by = list(by)
    agg = df.groupby(by)[list(metrics)].agg(["mean", "std", "count"])
    agg.columns = [f"{m}_{s}" for m, s in agg.columns]
    return agg.reset_index()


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


def glue_table(name: str, df: pd.DataFrame, columns: Iterable[str] | None = None) -> pd.DataFrame:
    """Glue a table (as records) into the executed notebook and return it for display."""
    import scrapbook as sb

    sb.glue(name, records(df, columns))
    return df if columns is None else df[list(columns)]


def glue_numbers(**numbers: Any) -> dict:
    """Glue scalars, each under its own name; returns them (JSON-safe) for display."""
    import scrapbook as sb

    out = {k: _jsonable(v) for k, v in numbers.items()}
    for k, v in out.items():
        sb.glue(k, v)
    return out


# ---- advslam report --------------------------------------------------------------------------------------

def load_results(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path} not found; run `advslam batch params/....yaml` first")
    doc = json.loads(path.read_text())
    if "jobs" not in doc:
        raise ConfigError(f"{path}: no 'jobs' (not written by advslam batch?)")
    return doc


def scrap_frame(results: dict, scrap: str) -> pd.DataFrame:
    """One scrap's records over every job that glued it, with a ``job`` column."""
    frames = []
    for job, entry in results["jobs"].items():
        value = entry["scraps"].get(scrap)
        if value is None:
            continue
        rows = value if isinstance(value, list) else [value]
        frames.append(pd.DataFrame(rows).assign(job=job))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _order(index: Iterable[str]) -> list[str]:
    known = [s for s in STUDY_SEQUENCES if s in index]
    return known + sorted(s for s in index if s not in STUDY_SEQUENCES)


def eps_table(all_frames: pd.DataFrame, metric: str, method: str = "fgsm",
              random_weights: bool = False) -> pd.DataFrame:
    """Study's Tables 1-2: sequence x (baseline, eps...) of ``metric`` for All-frames ``method`` from the
    attack's surrogate, or with ``random_weights`` from the random-weights control surrogate (never mixed)."""
    if all_frames.empty:
        return pd.DataFrame()
    base = all_frames[all_frames["method"] == "none"].groupby("sequence")[metric].mean().rename("baseline")
    att = all_frames[all_frames["method"] == method]
    is_random = (att["surrogate"] if "surrogate" in att else pd.Series("", index=att.index)) \
        == surrogate_name(RANDOM_SURROGATE)
    att = att[is_random] if random_weights else att[~is_random]
    if att.empty:
        return pd.DataFrame()
    piv = att.pivot_table(index="sequence", columns="eps", values=metric, aggfunc="mean")
    piv.columns = [f"eps={c:g}" for c in piv.columns]
    table = pd.concat([base, piv], axis=1)
    return table.loc[_order(table.index)]


def control_table(all_frames: pd.DataFrame, metric: str) -> pd.DataFrame:
    """The noise control beside Tables 1-2: "mean ± std (n seeds)" per sequence and eps."""
    noise = all_frames[all_frames["method"] == "noise"] if not all_frames.empty else all_frames
    if noise.empty:
        return pd.DataFrame()
    g = noise.groupby(["sequence", "eps"])[metric].agg(["mean", "std", "count"]).reset_index()
    g["cell"] = [f"{m:.4g} ± {0.0 if pd.isna(s) else s:.2g} (n={int(c)})"
                 for m, s, c in zip(g["mean"], g["std"], g["count"])]
    piv = g.pivot(index="sequence", columns="eps", values="cell")
    piv.columns = [f"noise eps={c:g}" for c in piv.columns]
    return piv.loc[_order(piv.index)]


def detection_table(results: dict) -> pd.DataFrame:
    """Study's Table 3: per sequence, % frames with a detection and mean % of the image inside boxes."""
    df = scrap_frame(results, "detection_stats")
    if df.empty:
        return df
    cols = ["sequence", "detector", "frames", "frames_with_detection_pct", "mean_box_area_pct",
            "mean_box_area_pct_detected", "mean_detections"]
    df = df[[c for c in cols if c in df]].set_index("sequence")
    return df.loc[_order(df.index)]


def transfer_table(results: dict, metric: str = "ate_increase_m") -> pd.DataFrame:
    """Surrogate x front end: mean ``metric`` of FGSM All-frames over sequences (and eps, if several)."""
    df = scrap_frame(results, "transfer")
    if df.empty or metric not in df:
        return pd.DataFrame()
    return df.pivot_table(index="surrogate", columns="features", values=metric, aggfunc="mean")


def markdown_table(df: pd.DataFrame, digits: int = 4) -> str:
    # By hand: pandas' to_markdown needs `tabulate`, a dependency for ten lines of pipe table.
    if df.empty:
        return "_no results_\n"

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "–" if not math.isfinite(v) else f"{v:.{digits}f}"
        return str(v)

    head = [str(df.index.name or "")] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join([str(i)] + [cell(v) for v in row]) + " |"
              for i, row in zip(df.index, df.itertuples(index=False))]
    return "\n".join(lines) + "\n"


def write_report(results_path: str | Path = "reports/results.json", out: str | Path = "reports") -> dict:
    """Write ``tables/*.csv|md``, collect figures under ``figures/`` and ``README.md`` with provenance."""
    results = load_results(results_path)
    out = Path(out)
    tables_dir = out / "tables"
    all_frames = scrap_frame(results, "all_frames")
    tables = {
        "table1_ate": (eps_table(all_frames, "ate_mean_origin_m"),
                       "Table 1: mean ATE (m, origin-aligned) per sequence, FGSM All-frames vs ε"),
        "table1_noise_control": (control_table(all_frames, "ate_mean_origin_m"),
                                 "Table 1 control: random-sign noise of the same ε, over seeds"),
        "table1_random_weights_control": (eps_table(all_frames, "ate_mean_origin_m", random_weights=True),
                                          "Table 1 control: FGSM from the random-weights surrogate "
                                          f"({RANDOM_SURROGATE})"),
        "table2_untracked": (eps_table(all_frames, "untracked_pct"),
                             "Table 2: % untracked frames, FGSM All-frames vs ε"),
        "table2_noise_control": (control_table(all_frames, "untracked_pct"),
                                 "Table 2 control: random-sign noise, % untracked over seeds"),
        "table3_detections": (detection_table(results), "Table 3: detection statistics"),
        "transfer_ate_increase": (transfer_table(results),
                                  "Transfer: ATE increase (m) over the clean run, surrogate x front end"),
    }
    md = []
    for name, (df, title) in tables.items():
        if not df.empty:
            atomic_write_text(tables_dir / f"{name}.csv", df.to_csv())
            atomic_write_text(tables_dir / f"{name}.md", markdown_table(df))
        md.append(f"### {title}\n\n{markdown_table(df)}")

    figures = []
    for job, entry in sorted(results["jobs"].items()):
        src = entry["parameters"].get("figures_dir")
        if not src or not Path(src).is_dir():
            continue
        dst = out / "figures" / job
        for png in sorted(Path(src).glob("*.png")):
            target = dst / png.name
            if png.resolve() != target.resolve():
                dst.mkdir(parents=True, exist_ok=True)
                shutil.copy2(png, target)
            figures.append(target.relative_to(out))

    prov = provenance({"results": str(results_path)})
    data = {}
    for job, entry in results["jobs"].items():
        seq = entry["parameters"].get("sequence")
        if isinstance(seq, str) and seq != "synthetic":
            try:
                data[seq] = sequence_checksum(resolve_sequence(seq, data_dir=entry["parameters"].get(
                    "data_dir", "data")))
            except DataError:
                data[seq] = "missing"
    lines = ["# advslam results", "",
             "Generated by `advslam report` from the executed notebooks of `advslam batch`; every number is a "
             "scrapbook scrap of one of `notebooks/` (see `results.csv`).", "", *md, "## Figures", ""]
    lines += [f"- [{f}]({f})" for f in figures] or ["_none_"]
    lines += ["", "## Jobs", "", "| job | notebook | parameters |", "|---|---|---|"]
    for job, entry in sorted(results["jobs"].items()):
        params = ", ".join(f"{k}={v}" for k, v in sorted(entry["parameters"].items()))
        lines.append(f"| {job} | {entry['notebook']} | {params} |")
    lines += ["", "## Provenance", "", f"- git: `{prov['git_sha']}` (advslam {prov['advslam']})",
              f"- machine: {prov['machine']}, Python {prov['python']}",
              "- packages: " + ", ".join(f"{k} {v}" for k, v in sorted(prov["packages"].items())),
              "- data (sha256 of the sequence list files):"]
    lines += [f"  - {k}: `{v}`" for k, v in sorted(data.items())] or ["  - synthetic only"]
    lines.append(f"- batch provenance: see `{Path(results_path).name}` -> provenance")
    atomic_write_text(out / "README.md", "\n".join(lines) + "\n")
    return {name: df for name, (df, _) in tables.items()}
