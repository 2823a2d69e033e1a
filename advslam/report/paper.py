"""The study's published numbers (``advslam/data/paper_reference.yaml``) beside this project's, for the report.

The reference file holds only numbers known without the paper at hand; its other cells are null ("not available
offline") for someone with the paper to fill in. Every cell is shown with this project's value for the same
table, schedule, sequence and eps (FGSM from the pretrained surrogate), or "not run". This project's sequences
that the study did not use get their own rows, marked "not in the study", so the values it does have stand beside
the grid.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import yaml

from advslam.errors import DataError

REFERENCE = Path(__file__).parents[1] / "data" / "paper_reference.yaml"
NOT_OFFLINE, NOT_RUN, NOT_IN_STUDY = "not available offline", "not run", "not in the study"
#: Reference table -> the metric of the run records it compares with (None: not measured by this project).
TABLE_METRICS = {"table1_ate": "ate_mean_origin_m", "table2_untracked": "untracked_pct", "dxslam_ate": None}
#: Reference schedule -> the scrap whose runs it compares with.
SCHEDULE_SCRAPS = {"all": "all_frames", "time": "time_adaptive", "spatial": "spatial"}
ATTACK = "fgsm"


def load_reference(path: str | Path = REFERENCE) -> dict:
    """The reference data, checked for the keys the report reads."""
    path = Path(path)
    try:
        ref = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DataError(f"{path}: cannot read the paper's reference data ({exc})") from None
    for key in ("citation", "sequences", "eps", "schedules", "headline", "time_adaptive_example", "tables"):
        if not isinstance(ref, dict) or key not in ref:
            raise DataError(f"{path}: no '{key}' (see the comment at the top of the file for its layout)")
    for name, table in ref["tables"].items():
        for sched, rows in table.items():
            if sched in ("title", "unit"):
                continue
            if sched not in ref["schedules"] or not isinstance(rows, dict):
                raise DataError(f"{path}: tables.{name}.{sched} is not one of the schedules "
                                f"{', '.join(ref['schedules'])} mapping sequence -> eps -> value")
    return ref


def _eps_key(eps: float) -> float:
    return round(float(eps), 6)


def project_values(results: dict, metric: str, schedule: str) -> dict[tuple[str, float], float]:
    """(sequence, eps) -> this project's mean ``metric`` of FGSM from the pretrained surrogate, ``schedule``."""
    frames = [pd.DataFrame(e["scraps"][SCHEDULE_SCRAPS[schedule]]) for e in results["jobs"].values()
              if isinstance(e["scraps"].get(SCHEDULE_SCRAPS[schedule]), list)]
    if not frames:
        return {}
    df = pd.concat(frames, ignore_index=True)
    if metric not in df or "sequence" not in df:
        return {}
    sur = df["surrogate"].astype(str) if "surrogate" in df else pd.Series("", index=df.index)
    df = df[(df["method"] == ATTACK) & ~sur.str.startswith("random:")]
    if "schedule" in df:  # the schedule controls (random frames / boxes) glued beside the adaptive runs
        df = df[df["schedule"] == schedule]
    return {(s, _eps_key(e)): float(v) for (s, e), v in df.groupby(["sequence", "eps"])[metric].mean().items()}


def _num(v: float, unit: str) -> str:
    return f"{v:.4g}{' m' if unit == 'm' else ' %'}"


def comparison_tables(results: dict, ref: dict) -> dict[str, tuple[pd.DataFrame, list[str]]]:
    """Per reference table: the rows (schedule, sequence) that have a number on either side, columns eps,
    cells "paper · here"; and the rows with none (every cell "not available offline" and "not run")."""
    out = {}
    eps_list = [_eps_key(e) for e in ref["eps"]]
    for name, table in ref["tables"].items():
        metric, unit = TABLE_METRICS.get(name), table.get("unit", "")
        rows, empty = {}, []
        for sched, study_name in ref["schedules"].items():
            if sched not in table:
                continue
            ours = project_values(results, metric, sched) if metric else {}
            extra = sorted({s for s, _ in ours} - set(ref["sequences"]))
            for seq in [*ref["sequences"], *extra]:
                paper_row = {_eps_key(k): v for k, v in (table[sched].get(seq) or {}).items()}
                if seq not in extra and all(paper_row.get(e) is None for e in eps_list) and \
                        not any((seq, e) in ours for e in eps_list):
                    empty.append(f"{study_name}, {seq}")
                    continue
                cells = {}
                for e in eps_list:
                    p = (NOT_IN_STUDY if seq in extra else
                         NOT_OFFLINE if paper_row.get(e) is None else _num(paper_row[e], unit))
                    h = _num(ours[(seq, e)], unit) if (seq, e) in ours else NOT_RUN
                    cells[f"eps={e:g}"] = f"{p} · {h}"
                rows[f"{study_name}, {seq}"] = cells
        df = pd.DataFrame.from_dict(rows, orient="index")
        df.index.name = "schedule, sequence"
        out[name] = (df, empty)
    return out


def headline_lines(results: dict, ref: dict) -> list[str]:
    """The headline (most frames untracked at the largest budget) and the Time-Adaptive example, paper vs here."""
    top = _eps_key(max(ref["eps"]))
    lines = []
    worst = None
    for sched in SCHEDULE_SCRAPS:
        for (seq, e), v in project_values(results, "untracked_pct", sched).items():
            if e == top and (worst is None or v > worst[0]):
                worst = (v, seq, ref["schedules"][sched])
    h = ref["headline"]
    here = (f"{worst[0]:.4g} % ({worst[2]}, {worst[1]}, ε = {top:g})" if worst else
            f"{NOT_RUN} (no FGSM run at ε = {top:g})")
    verdict = ("" if worst is None or worst[0] >= h["max_untracked_pct"] else
               ": not reproduced here (on other sequences and set-up: see Limitations)")
    lines.append(f"- Most frames untracked at {h['at']}: paper up to {h['max_untracked_pct']:g} %; here {here}{verdict}.")
    ex = ref["time_adaptive_example"]
    e = _eps_key(ex["eps"])
    time_ate = project_values(results, "ate_mean_origin_m", "time")
    all_ate = project_values(results, "ate_mean_origin_m", "all")
    frac = {k: 100 * v for k, v in project_values(results, "attacked_frac", "time").items()}
    paper = (f"ATE {ex['time_adaptive']['ate_m']:g} m with {ex['time_adaptive']['attacked_pct']:g} % of frames "
             f"attacked against {ex['all_frames']['ate_m']:g} m All-frames")
    parts = []
    for s in sorted({s for s, k in time_ate if k == e}):
        other = "" if s == ex["sequence"] else f" (not {ex['sequence']})"
        versus = f"{all_ate[(s, e)]:.4g} m All-frames" if (s, e) in all_ate else f"All-frames {NOT_RUN}"
        n_time, n_all = _job_frames(results, "time", s), _job_frames(results, "all", s)
        if (s, e) in all_ate and n_time != n_all:  # ATE grows with the length of the run: say so, do not compare
            versus = (f"All-frames {NOT_RUN} on the same {_frames_text(n_time)} (on {_frames_text(n_all)}: "
                      f"{all_ate[(s, e)]:.4g} m)")
        parts.append(f"{s}{other}: ATE {time_ate[(s, e)]:.4g} m with {frac.get((s, e), float('nan')):.0f} % "
                     f"attacked against {versus}")
    here = "; ".join(parts) or NOT_RUN
    lines.append(f"- Time-Adaptive example, {ex['sequence']}, ε = {ex['eps']:g}: paper {paper}; here {here}.")
    return lines


def _job_frames(results: dict, schedule: str, sequence: str) -> set:
    """The ``frames`` parameter of the jobs whose ``schedule`` scrap has runs of ``sequence``."""
    scrap = SCHEDULE_SCRAPS[schedule]
    return {e["parameters"].get("frames") for e in results["jobs"].values()
            if isinstance(e["scraps"].get(scrap), list)
            and any(isinstance(r, dict) and r.get("sequence") == sequence for r in e["scraps"][scrap])}


def _frames_text(frames: set) -> str:
    return " / ".join("all frames" if f is None else f"first {f} frames" for f in sorted(frames, key=str))


def paper_intro(ref: dict) -> list[str]:
    """The section's opening: the citation and how to read a cell."""
    c = ref["citation"]
    cite = f"{c['authors']}, \"{c['title']}\"" + "".join(f", {c[k]}" for k in ("venue", "year", "url") if c.get(k))
    return [f"Reference: {cite} (numbers from `advslam/data/paper_reference.yaml`; source: {ref.get('source')}). "
            f"A cell reads *paper · here*: \"{NOT_OFFLINE}\" where the file has no number yet (fill it in from the "
            f"paper), \"{NOT_RUN}\" where this project has no run of that sequence, schedule and ε; this "
            f"project's sequences that the study did not use are marked \"{NOT_IN_STUDY}\"."]
