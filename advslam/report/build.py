"""``advslam report``: the study's Tables 1-3 and the transfer table from a batch's ``results.json``.

Notebooks glue their tables (:mod:`advslam.study.notebook`) as lists of records under fixed scrap names, one row per
run, each with its ``sequence``: ``all_frames`` (02), ``rate`` (03), ``targeted`` (07), ``depth`` (08),
``transfer`` (09) and ``detection_stats`` (05, one mapping). The report concatenates a scrap over every job
and pivots it into tables (CSV and Markdown) and ``README.md``, whose sections are, in order: **Findings**
(:mod:`advslam.report.findings`: a sentence per attack against its noise control, with the verdict rule), **Paper vs
this project** (:mod:`advslam.report.paper`: the study's reference numbers beside this project's), **Limitations**
(what stands in for the study's set-up), the tables, the figures, the jobs and the provenance, with the result
of :func:`advslam.report.check.check_provenance` (``advslam report --check`` runs that check alone).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from advslam.errors import ConfigError, DataError
from advslam.core.provenance import atomic_write_text, provenance, sequence_checksum
from advslam.report.findings import findings_markdown
from advslam.report.paper import (DEFAULT_PROFILE, PROFILES, comparison_tables, detection_comparison,
                                  headline_lines, load_reference, paper_intro, text_lines, transfer_comparison)
from advslam.report.check import check_provenance
from advslam.study.notebook import RANDOM_SURROGATE, STUDY_SEQUENCES, resolve_sequence, surrogate_name

logger = logging.getLogger(__name__)

#: What ``advslam batch`` writes for each job of ``results.json`` (checked before any table is built).
JOB_FIELDS = {"notebook": str, "parameters": dict, "scraps": dict}
#: The columns the tables read from each record of these scraps.
SCRAP_COLUMNS = {"all_frames": ("sequence", "method", "eps", "ate_mean_origin_m", "untracked_pct"),
                 "detection_stats": ("sequence",), "transfer": ("surrogate", "features")}


def load_results(path: str | Path) -> dict:
    """A batch's ``results.json``, checked: a mapping ``jobs`` of job name -> {notebook, parameters, scraps}."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path} not found; run `advslam batch params/....yaml --out DIR` first and give "
                          "`advslam report --out DIR`")
    try:
        doc = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc}); rerun `advslam batch` to rewrite it") from None
    where = f"{path}: not a results file of `advslam batch`"
    if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), dict):
        raise DataError(f"{where} (expected an object with a 'jobs' mapping)")
    for job, entry in doc["jobs"].items():
        if not isinstance(entry, dict):
            raise DataError(f"{where}: jobs.{job} is a {type(entry).__name__}, expected an object")
        for key, kind in JOB_FIELDS.items():
            if not isinstance(entry.get(key), kind):
                raise DataError(f"{where}: jobs.{job}.{key} is missing or not a{'n' if kind is dict else ''} "
                                f"{'object' if kind is dict else 'string'}")
        for scrap, needed in SCRAP_COLUMNS.items():
            value = entry["scraps"].get(scrap)
            for i, rec in enumerate(value if isinstance(value, list) else [] if value is None else [value]):
                missing = [c for c in needed if not isinstance(rec, dict) or c not in rec]
                if missing:
                    raise DataError(f"{where}: jobs.{job}.scraps.{scrap}[{i}] lacks {', '.join(missing)} "
                                    "(a notebook older than this report? rerun `advslam batch`)")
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
    """The study's sequences first, in its order, then the rest by name; within a sequence its profiles, the study's
    system class (orbslam2) first."""
    def key(row: str) -> tuple:
        seq, _, profile = str(row).partition(" · ")
        study = STUDY_SEQUENCES.index(seq) if seq in STUDY_SEQUENCES else len(STUDY_SEQUENCES)
        rank = PROFILES.index(profile) if profile in PROFILES else len(PROFILES)
        return study, seq, rank, profile
    return sorted(index, key=key)


def _rows(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its table row: the sequence, and the SLAM profile where the runs glue one
    ("fr1_xyz_head150 · orbslam2"): two systems' runs never share a cell."""
    if "profile" not in df or df["profile"].isna().all():
        return df.assign(row=df["sequence"])
    return df.assign(row=df["sequence"].astype(str) + " · " + df["profile"].fillna(DEFAULT_PROFILE).astype(str))


def eps_table(all_frames: pd.DataFrame, metric: str, method: str = "fgsm",
              random_weights: bool = False) -> pd.DataFrame:
    """Study's Tables 1-2: sequence (and profile) x (baseline, eps...) of ``metric`` for All-frames ``method``
    from the attack's surrogate, or with ``random_weights`` from the random-weights control surrogate (never
    mixed)."""
    if all_frames.empty:
        return pd.DataFrame()
    all_frames = _rows(all_frames)
    base = all_frames[all_frames["method"] == "none"].groupby("row")[metric].mean().rename("baseline")
    att = all_frames[all_frames["method"] == method]
    is_random = (att["surrogate"] if "surrogate" in att else pd.Series("", index=att.index)) \
        == surrogate_name(RANDOM_SURROGATE)
    att = att[is_random] if random_weights else att[~is_random]
    if att.empty:
        return pd.DataFrame()
    piv = att.pivot_table(index="row", columns="eps", values=metric, aggfunc="mean")
    piv.columns = [f"eps={c:g}" for c in piv.columns]
    table = pd.concat([base, piv], axis=1)
    table.index.name = "sequence"
    return table.loc[_order(table.index)]


def control_table(all_frames: pd.DataFrame, metric: str) -> pd.DataFrame:
    """The noise control beside Tables 1-2: "mean ± std (n seeds)" per sequence and eps."""
    noise = all_frames[all_frames["method"] == "noise"] if not all_frames.empty else all_frames
    if noise.empty:
        return pd.DataFrame()
    g = _rows(noise).groupby(["row", "eps"])[metric].agg(["mean", "std", "count"]).reset_index()
    g["cell"] = [f"{m:.4g} ± {0.0 if pd.isna(s) else s:.2g} (n={int(c)})"
                 for m, s, c in zip(g["mean"], g["std"], g["count"])]
    piv = g.pivot(index="row", columns="eps", values="cell")
    piv.columns = [f"noise eps={c:g}" for c in piv.columns]
    piv.index.name = "sequence"
    return piv.loc[_order(piv.index)]


def spread_table(clean: pd.DataFrame, metrics: Sequence[str] = ("ate_mean_origin_m", "ate_rmse_se3_m",
                                                                  "untracked_pct")) -> pd.DataFrame:
    """The clean runs over SLAM seeds, per sequence: mean, 95 % t interval and the coefficient of variation of
    each metric. The seed only reorders the samples of RANSAC, which the LM refinement and the pose optimisation
    then wash out, so this spread is measured, not assumed: 0 says the SLAM is deterministic on these frames
    and every cell's spread comes from its attack's or noise's seeds."""
    from advslam.report.stats import mean_ci

    if clean.empty:
        return pd.DataFrame()
    rows = []
    for seq, g in clean.groupby("sequence", sort=False):
        row: dict = {"sequence": seq, "seeds": len(g)}
        for m in metrics:
            est = mean_ci(g[m].astype(float).tolist())
            row[f"{m} mean"] = est.mean
            row[f"{m} 95% CI"] = f"{est.low:.4g}–{est.high:.4g}" if len(g) > 1 else "–"
            std = float(g[m].std(ddof=1)) if len(g) > 1 else float("nan")
            row[f"{m} cv %"] = 100 * std / est.mean if est.mean else float("nan")
        rows.append(row)
    df = pd.DataFrame(rows).set_index("sequence")
    return df.loc[_order(df.index)]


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


def breakpoint_table(results: dict) -> pd.DataFrame:
    """Notebook 10's break points, one row per (sequence, profile, front end, attack)."""
    df = scrap_frame(results, "breakpoints")
    if df.empty:
        return df
    return df.drop(columns="job").set_index(["sequence", "profile", "features", "attack"])


def batch_markdown(out: Path, jobs_in_results: Iterable[str] = ()) -> list[str]:
    """The Batch section from the invocation records in ``out`` (``batch.json``, and ``batch.N.json`` of earlier
    invocations into it, :func:`advslam.batch.runner.batch_records`): each invocation's wall time, machine, workers
    and commit; whether one invocation ran every job of the results (``jobs_in_results``) itself and was not
    interrupted (one uninterrupted batch); and where the time went, job by job, from the invocation that
    executed the job (a later invocation may reuse runs an earlier one cached: its minutes are its own)."""
    from advslam.batch.runner import batch_records

    records = [(p.name, json.loads(p.read_text())) for p in batch_records(out)]
    if not records:
        return ["", "## Batch", "", "_no batch.json beside the results: wall time unknown_"]
    lines = ["", "## Batch", ""]
    ran: dict[str, tuple[str, float]] = {}
    for name, b in records:
        jobs = b.get("jobs", [])
        status = pd.Series([j["status"] for j in jobs]).value_counts().to_dict() if jobs else {}
        wall = b.get("wall_seconds")
        busy = sum(float(j.get("seconds") or 0) for j in jobs if j["status"] == "done")
        done = {j["name"] for j in jobs if j["status"] == "done"}
        whole = bool(done) and not b.get("interrupted") and done >= set(jobs_in_results or done) \
            and status.get("done", 0) == len(jobs)
        lines.append(
            f"- `{name}`: `advslam batch {b.get('params_file', '?')}` started {b.get('started', '?')} at "
            f"`{b.get('git_sha', '?')}` on {b.get('machine', '?')} with {b.get('workers', '?')} worker(s): "
            + (f"wall time {wall / 60:.1f} min" if isinstance(wall, (int, float)) else "wall time not recorded")
            + f", {busy / 60:.1f} min of notebook time; "
            + ("one uninterrupted batch: every job executed in it." if whole else
               "jobs by status: " + ", ".join(f"{v} {k}" for k, v in status.items())
               + (" (interrupted)" if b.get("interrupted") else "")
               + (f", {len(done)} of the {len(set(jobs_in_results))} jobs of the results"
                  if jobs_in_results else "") + "."))
        for j in jobs:
            if j["status"] == "done":
                ran[j["name"]] = (name, float(j.get("seconds") or 0))
    lines += ["", "Per job, the invocation that executed it and its minutes there (runs it found in the run cache "
              "cost it nothing):", "", "| job | executed by | minutes |", "|---|---|---|"]
    lines += [f"| {job} | `{by}` | {sec / 60:.1f} |" for job, (by, sec) in sorted(ran.items(), key=lambda kv: -kv[1][1])]
    return lines


def whitebox_table(results: dict) -> pd.DataFrame:
    """Notebook 11's summary, one row per (sequence, attack), strongest first within a sequence."""
    df = scrap_frame(results, "whitebox_summary")
    if df.empty:
        return df
    seq = {job: e["parameters"].get("sequence", job) for job, e in results["jobs"].items()}
    df = df.assign(sequence=df["job"].map(seq))
    cols = ["sequence", "attack", "kind", "seeds", "ratio_mean", "ratio_ci_low", "ratio_ci_high",
            "median_inliers_mean", "lost_pct_mean", "ate_rmse_mean", "goal_met"]
    return df[[c for c in cols if c in df]].set_index(["sequence", "attack"])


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


def _used(results: dict, column: str, scraps: Iterable[str] | None = None) -> list[str]:
    """The distinct values of ``column`` over the run records of the results (``scraps``: only those)."""
    seen = set()
    for entry in results["jobs"].values():
        for name, value in entry["scraps"].items():
            if isinstance(value, list) and (scraps is None or name in scraps):
                seen |= {str(r[column]) for r in value if isinstance(r, dict) and r.get(column) not in (None, "-")}
    return sorted(seen)


def limitations_markdown(results: dict) -> list[str]:
    """The Limitations section: what stands in for the study's data, surrogate, front end and detector, from
    what these results used, and what that can and cannot show."""
    runs = {}
    for entry in results["jobs"].values():
        p = entry["parameters"]
        if isinstance(p.get("sequence"), str):
            runs.setdefault(p["sequence"], set()).add("all" if p.get("frames") is None else str(p["frames"]))
    seqs = ", ".join(f"{s} ({'/'.join(sorted(n))} frames)" for s, n in sorted(runs.items())) or "none"
    surrogates = ", ".join(s for s in _used(results, "surrogate") if not s.startswith("noise")) or "none"
    fronts = ", ".join(_used(results, "features")) or "none"
    detectors = ", ".join(sorted({str(e["scraps"]["detection_stats"].get("detector")) for e in results["jobs"].values()
                                  if isinstance(e["scraps"].get("detection_stats"), dict)})) or "none"
    study = ", ".join(STUDY_SEQUENCES)
    return ["## Limitations", "",
            "What stands in for the study's set-up here, and what that means for the numbers above:", "",
            f"- **Data.** Sequences run: {seqs}. The study runs its five full TUM sequences ({study}); the "
            "offline batch has a 150-frame head of fr1_xyz and a rendered synthetic sequence. A head of a few "
            "seconds can show whether tracking degrades under attack, not the long-term drift, relocalisation "
            "failures or loop closures of a full sequence, so its ATE and % untracked are not the study's cells "
            "(the Paper vs this project table keeps them apart).",
            f"- **Surrogate.** Used: {surrogates}. The study computes FGSM/PGD on InceptionResNetV2; here a "
            "TFLite MobileNetV2 (V1 where named) and the same net with random weights (control). A smaller "
            "surrogate may transfer less, so \"no effect beyond noise\" here does not refute the study's "
            "transfer; an effect here is evidence that transfer from an ImageNet classifier exists at all.",
            f"- **SLAM front end.** Used: {fronts}. The study attacks GCNv2-SLAM and DXSLAM (HF-Net); here "
            "XFeat, ALIKED and DISK (learned) and ORB (classical) in one RGB-D SLAM whose pose can also come from "
            "dense RGB-D odometry (Open3D; `pose_source` in each run's frames.csv), which an RGB-only attack "
            "does not touch, so its % untracked is not comparable one to one with the study's.",
            f"- **Detector** (Spatially-Adaptive): {detectors}. The study uses YOLOv4; here Yolo-Fastest on the "
            "real frames and the renderer's true boxes (oracle) on the synthetic sequence: fewer, looser boxes "
            "change which pixels are attacked.",
            "- **Seeds.** The noise control runs over `noise_seeds` (five in the batches); a prediction interval "
            "from so few values is wide (t = 2.78 at five) and assumes normal scatter, so a verdict near its edge "
            "is weak evidence either way.", ""]


def write_report(results_path: str | Path, out: str | Path) -> dict:
    """Write ``tables/*.csv|md``, collect figures under ``figures/`` and ``README.md`` with provenance into
    ``out``, from the batch's ``results_path``; returns the tables by name."""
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
        "clean_spread": (spread_table(scrap_frame(results, "clean_spread")),
                         "The clean run over SLAM seeds (the seed reorders RANSAC's samples; a spread of 0 "
                         "means the SLAM is deterministic on these frames)"),
        "table3_detections": (detection_table(results), "Table 3: detection statistics"),
        "whitebox_transfer": (whitebox_table(results), "White box vs transfer: median inliers as a fraction of the "
                                                       "luma-matched noise control's, per-seed pairs (notebook 11)"),
        "breakpoints": (breakpoint_table(results), "Break points: eps* (>= 5 % LOST), advantage over noise, "
                                                   "margin left (notebook 10)"),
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
    ref = load_reference()
    paper = ["## Paper vs this project", "", *paper_intro(ref), "", *headline_lines(results, ref), ""]
    for name, df in comparison_tables(results, ref).items():
        paper += [f"### {ref['tables'][name].get('title', name)} (paper · here)", "", markdown_table(df)]
    paper += ["### Table 3: frames with detections and pixels inside boxes (paper, YOLOv4 · here)", "",
              markdown_table(detection_comparison(results, ref)),
              "### Table 4: % untracked, All-frames FGSM transferred to another SLAM (paper, DXSLAM · here, "
              "another front end of this SLAM)", "", markdown_table(transfer_comparison(results, ref)),
              *text_lines(ref), ""]
    lines = ["# advslam results", "",
             "Generated by `advslam report` from the executed notebooks of `advslam batch`; every number is a "
             "scrapbook scrap of one of `notebooks/` (see `results.csv`).", "",
             *findings_markdown(results), *paper, *limitations_markdown(results), "## Tables", "", *md,
             "## Figures", ""]
    lines += [f"- [{f}]({f})" for f in figures] or ["_none_"]
    lines += ["", "## Jobs", "", "| job | notebook | parameters |", "|---|---|---|"]
    for job, entry in sorted(results["jobs"].items()):
        params = ", ".join(f"{k}={v}" for k, v in sorted(entry["parameters"].items()))
        lines.append(f"| {job} | {entry['notebook']} | {params} |")
    lines += batch_markdown(Path(results_path).parent, results["jobs"])
    batch = results.get("provenance") or {}
    check = check_provenance(results)
    lines += ["", "## Provenance", "",
              f"- git: `{batch.get('git_sha', 'unknown')}` (the batch's commit, as in `{Path(results_path).name}`; "
              f"advslam {batch.get('advslam', prov['advslam'])})",
              f"- report written at `{prov['git_sha']}`",
              f"- {check.summary()}" + ("" if check.ok else ": " + "; ".join(check.problems)),
              f"- machine: {batch.get('machine', prov['machine'])}, Python {batch.get('python', prov['python'])}",
              "- packages: " + ", ".join(f"{k} {v}" for k, v in sorted(batch.get("packages",
                                                                                  prov["packages"]).items())),
              "- data (sha256 of the sequence list files):"]
    lines += [f"  - {k}: `{v}`" for k, v in sorted(data.items())] or ["  - synthetic only"]
    lines.append(f"- batch provenance: see `{Path(results_path).name}` -> provenance")
    atomic_write_text(out / "README.md", "\n".join(lines) + "\n")
    return {name: df for name, (df, _) in tables.items()}
