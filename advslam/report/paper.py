"""The study's published numbers (``advslam/data/paper_reference.yaml``) beside this project's, for the report.

Every cell of the study's Tables 1-4 is shown as *paper · here*, where *here* is this project's value for the
same table, schedule and eps on the study sequence's **analogue**: the sequence of this project closest to it in
motion (the reference file's ``analogues``, each with a label saying what it is), or the study's sequence itself
where this project ran it (``params/paper.yaml``). Where
this project ran several SLAM profiles, *here* lists them in :data:`PROFILES` order (``orbslam2`` is the study's
system class: ORB-SLAM2 with a CNN front end). "not run" marks a cell this project has no run for.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import yaml

from advslam.errors import DataError

REFERENCE = Path(__file__).parents[1] / "data" / "paper_reference.yaml"
NOT_RUN = "not run"
#: Profiles in the order a cell lists them: the study's system class first.
PROFILES = ("orbslam2", "full", "vo")
#: The profile of run records from before the profile was glued (the default of ``SlamConfig``).
DEFAULT_PROFILE = "full"
#: Reference table -> the metric of the run records it compares with.
TABLE_METRICS = {"table1_ate_m": "ate_mean_origin_m", "table2_untracked_pct": "untracked_pct"}
#: Reference schedule -> the scrap whose runs it compares with.
SCHEDULE_SCRAPS = {"all": "all_frames", "time": "time_adaptive", "spatial": "spatial"}
ATTACK = "fgsm"
_REQUIRED = ("citation", "sequences", "eps", "schedules", "headline", "tables", "table3_yolo",
             "table4_dxslam_untracked_pct", "time_adaptive_example", "ate_increase_at_eps", "text", "analogues")


def load_reference(path: str | Path = REFERENCE) -> dict:
    """The reference data, checked for the layout the report reads (one message naming the key that is off)."""
    path = Path(path)
    try:
        ref = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DataError(f"{path}: cannot read the paper's reference data ({exc})") from None
    for key in _REQUIRED:
        if not isinstance(ref, dict) or key not in ref:
            raise DataError(f"{path}: no '{key}' (see the comment at the top of the file for its layout)")
    n = len(ref["eps"])
    for name, table in ref["tables"].items():
        for seq, row in (table.get("rows") or {}).items():
            bad = [s for s in ref["schedules"] if not (isinstance(row.get(s), list) and len(row[s]) == n)]
            if "baseline" not in row or bad:
                raise DataError(f"{path}: tables.{name}.rows.{seq} needs 'baseline' and, for each of "
                                f"{', '.join(ref['schedules'])}, a list of {n} values (one per eps); check {bad}")
    missing = [s for s in ref["sequences"] if s not in ref["analogues"]]
    if missing:
        raise DataError(f"{path}: analogues: no entry for {missing}; give each study sequence this project's "
                        "closest sequence and a label saying what it is")
    return ref


def _eps_key(eps: float) -> float:
    return round(float(eps), 6)


def _runs(results: dict, scrap: str) -> pd.DataFrame:
    frames = [pd.DataFrame(e["scraps"][scrap]) for e in results["jobs"].values()
              if isinstance(e["scraps"].get(scrap), list) and e["scraps"][scrap]]
    if not frames:
        return pd.DataFrame()
    df = pd.concat(frames, ignore_index=True)
    if "profile" not in df:
        df["profile"] = DEFAULT_PROFILE
    df["profile"] = df["profile"].fillna(DEFAULT_PROFILE)
    return df


def project_values(results: dict, metric: str, schedule: str, *, scrap: str | None = None,
                   features: str | None = None) -> dict[tuple, float]:
    """(sequence, eps, profile) -> this project's mean ``metric`` of FGSM from a pretrained surrogate under
    ``schedule``, and (sequence, "baseline", profile) -> the clean run's; ``features`` keeps one front end
    (else all: the notebooks that vary it say so in their own scrap)."""
    df = _runs(results, scrap or SCHEDULE_SCRAPS[schedule])
    if df.empty or not {metric, "sequence", "method", "eps"} <= set(df.columns):
        return {}
    if features is not None and "features" in df:
        df = df[df["features"] == features]
    sur = df["surrogate"].astype(str) if "surrogate" in df else pd.Series("", index=df.index)
    out: dict[tuple, float] = {}
    clean = df[df["method"] == "none"]
    for (s, p), v in clean.groupby(["sequence", "profile"])[metric].mean().items():
        out[(s, "baseline", p)] = float(v)
    att = df[(df["method"] == ATTACK) & ~sur.str.startswith("random:")]
    if "schedule" in att:  # the schedule controls (random frames / boxes) glued beside the adaptive runs
        att = att[att["schedule"] == schedule]
    for (s, e, p), v in att.groupby(["sequence", "eps", "profile"])[metric].mean().items():
        out[(s, _eps_key(e), p)] = float(v)
    return out


def _num(v: float, unit: str) -> str:
    return f"{v:.3g}{' m' if unit == 'm' else ' %'}"


def _beside(ref: dict, seq: str, *values: dict) -> str:
    """The sequence of this project set beside the study's ``seq``: the same one where it was run (a full-grid
    parameter file runs the study's own sequences), else its labelled analogue."""
    if any(k[0] == seq for v in values for k in v):
        return seq
    return ref["analogues"][seq]["sequence"]


def _here(ours: dict, seq: str, key, unit: str, names: tuple[str, ...] = PROFILES) -> str:
    """This project's cell: one value per profile present (named when more than one), or "not run"."""
    vals = [(p, ours[(seq, key, p)]) for p in names if (seq, key, p) in ours]
    if not vals:
        return NOT_RUN
    if len(vals) == 1:
        return _num(vals[0][1], unit)
    return " / ".join(f"{p} {_num(v, unit)}" for p, v in vals)


def comparison_tables(results: dict, ref: dict) -> dict[str, pd.DataFrame]:
    """Tables 1 and 2: one row per (schedule, study sequence) with the analogue it is set beside, columns
    baseline and the five eps, every cell "paper · here"."""
    out = {}
    eps_list = [_eps_key(e) for e in ref["eps"]]
    for name, table in ref["tables"].items():
        metric, unit = TABLE_METRICS.get(name), table.get("unit", "")
        rows = []
        base = project_values(results, metric, "all") if metric else {}  # the clean runs, for every schedule's row
        for sched, study_name in ref["schedules"].items():
            ours = project_values(results, metric, sched) if metric else {}
            for seq in ref["sequences"]:
                paper_row = table["rows"][seq]
                here = _beside(ref, seq, ours, base)
                row = {"schedule, study sequence": f"{study_name}, {seq}", "here": here,
                       "baseline": f"{_num(paper_row['baseline'], unit)} · {_here(base, here, 'baseline', unit)}"}
                for e, v in zip(eps_list, paper_row[sched]):
                    row[f"eps={e:g}"] = f"{_num(v, unit)} · {_here(ours, here, e, unit)}"
                rows.append(row)
        out[name] = pd.DataFrame(rows).set_index("schedule, study sequence")
    return out


def detection_comparison(results: dict, ref: dict) -> pd.DataFrame:
    """Table 3: per study sequence, the frames with a detection and the share of pixels inside boxes, paper
    (YOLOv4) · here (this project's detector on the analogue)."""
    ours = {}
    for e in results["jobs"].values():
        d = e["scraps"].get("detection_stats")
        if isinstance(d, dict) and d.get("sequence"):
            ours[d["sequence"]] = d
    t = ref["table3_yolo"]
    rows = []
    for seq in ref["sequences"]:
        here = seq if seq in ours else ref["analogues"][seq]["sequence"]
        d = ours.get(here)
        rows.append({"study sequence": seq, "here": here + (f" ({d['detector']})" if d else ""),
                     "% frames with detections": f"{t['pct_frames'][seq]:.3g} % · "
                                                 + (_num(d["frames_with_detection_pct"], "%") if d else NOT_RUN),
                     "% pixels in boxes": f"{t['pct_avg_pixels'][seq]:.3g} % · "
                                          + (_num(d["mean_box_area_pct_detected"], "%") if d else NOT_RUN)})
    return pd.DataFrame(rows).set_index("study sequence")


def transfer_comparison(results: dict, ref: dict) -> pd.DataFrame:
    """Table 4: All-frames FGSM % untracked transferred to another SLAM: the study's DXSLAM · this project's other
    front ends (notebook 09: the same attack, the SLAM's front end swapped), on the analogue."""
    df = _runs(results, "transfer")
    fronts = tuple(sorted(set(df["features"]) - {"xfeat"})) if not df.empty and "features" in df else ()
    per_front = {fe: project_values(results, "untracked_pct", "all", scrap="transfer", features=fe) for fe in fronts}
    eps_list = [_eps_key(e) for e in ref["eps"]]
    rows = []
    for seq, paper_row in ref["table4_dxslam_untracked_pct"].items():
        here = _beside(ref, seq, *per_front.values())

        def cell(key, seq=seq, here=here) -> str:
            vals = [f"{fe} {_here(per_front[fe], here, key, '%')}" for fe in fronts
                    if _here(per_front[fe], here, key, "%") != NOT_RUN]
            return " / ".join(vals) or NOT_RUN

        row = {"study sequence": seq, "here": here, "baseline": f"{_num(paper_row['baseline'], '%')} · "
                                                               f"{cell('baseline')}"}
        for e, v in zip(eps_list, paper_row["all"]):
            row[f"eps={e:g}"] = f"{_num(v, '%')} · {cell(e)}"
        rows.append(row)
    return pd.DataFrame(rows).set_index("study sequence")


def _breakpoint_line(results: dict) -> str | None:
    """Where the study's black box and the white box start to break tracking (notebook 10's eps*)."""
    df = pd.concat([pd.DataFrame(e["scraps"]["breakpoints"]) for e in results["jobs"].values()
                    if isinstance(e["scraps"].get("breakpoints"), list) and e["scraps"]["breakpoints"]]
                   or [pd.DataFrame()], ignore_index=True)
    if df.empty or "attack" not in df:
        return None
    parts = []
    for r in df.itertuples():
        if r.attack == "noise":
            continue
        star = (f"ε* = {r.eps_star:.3g}" if pd.notna(r.eps_star) else
                f"no ε ≤ 0.3 breaks every seed ({r.seeds_broken}/{r.seeds} seeds broke)")
        n = getattr(r, "frames", None)
        parts.append(f"{r.attack} on {r.sequence} {r.profile}/{r.features}: {star}"
                     + (f" over {int(n)} frames" if n is not None and pd.notna(n) else ""))
    return ("- Where tracking starts to break (≥ 5 % LOST; notebook 10): " + "; ".join(parts) + ".") if parts else None


def headline_lines(results: dict, ref: dict) -> list[str]:
    """The study's headline numbers beside this project's: the most frames untracked, the ATE increase at
    eps = 0.10, the break points, and the Time-Adaptive example."""
    top = _eps_key(max(ref["eps"]))
    lines = []
    t2 = ref["tables"]["table2_untracked_pct"]["rows"]
    table_max = max(((v, seq, ref["schedules"][s], e) for seq, row in t2.items() for s in ref["schedules"]
                     for e, v in zip(ref["eps"], row[s])), key=lambda cell: cell[0])  # the first, in table order
    worst = None
    for sched in SCHEDULE_SCRAPS:
        for (seq, e, p), v in project_values(results, "untracked_pct", sched).items():
            if e == top and (worst is None or v > worst[0]):
                worst = (v, seq, ref["schedules"][sched], p)
    here = (f"{worst[0]:.3g} % ({worst[2]}, {worst[1]}, profile {worst[3]}, ε = {top:g})" if worst else
            f"{NOT_RUN} (no FGSM run at ε = {top:g})")
    lines.append(f"- Most frames untracked: the study states up to {ref['headline']['max_untracked_pct']:g} %; its "
                 f"Table 2 peaks at {table_max[0]:g} % ({table_max[2]}, {table_max[1]}, ε = {table_max[3]:g}); here "
                 f"at ε = {top:g} at most {here}.")
    inc = ref["ate_increase_at_eps"]
    e = _eps_key(inc["eps"])
    ate = project_values(results, "ate_mean_origin_m", "all")
    parts = [f"{s} ({p}) {100 * (v / ate[(s, 'baseline', p)] - 1):+.0f} %" for (s, k, p), v in sorted(ate.items(), key=str)
             if k == e and ate.get((s, "baseline", p))]
    lines.append(f"- ATE increase at ε = {inc['eps']:g}, All-frames: the study, at least {inc['at_least_pct']:g} % on "
                 f"every sequence; here {'; '.join(parts) or NOT_RUN}.")
    bp = _breakpoint_line(results)
    if bp:
        lines.append(bp)
    ex = ref["time_adaptive_example"]
    e = _eps_key(ex["eps"])
    time_ate = project_values(results, "ate_mean_origin_m", "time")
    frac = {k: 100 * v for k, v in project_values(results, "attacked_frac", "time").items()}
    paper = (f"ATE {ex['time_adaptive']['ate_m']:g} m with {ex['time_adaptive']['attacked_pct']:g} % of frames "
             f"attacked against {ex['all_frames']['ate_m']:g} m All-frames")
    parts = []
    for (s, k, p) in sorted(time_ate, key=str):
        if k != e:
            continue
        versus = f"{ate[(s, e, p)]:.4g} m All-frames" if (s, e, p) in ate else f"All-frames {NOT_RUN}"
        n_time, n_all = _job_frames(results, "time", s), _job_frames(results, "all", s)
        if (s, e, p) in ate and n_time != n_all:  # ATE grows with the length of the run: say so, do not compare
            versus = (f"All-frames {NOT_RUN} on the same {_frames_text(n_time)} (on {_frames_text(n_all)}: "
                      f"{ate[(s, e, p)]:.4g} m)")
        other = "" if s == ex["sequence"] else f"not {ex['sequence']}; "
        parts.append(f"{s} ({other}{p}): ATE {time_ate[(s, k, p)]:.4g} m with "
                     f"{frac.get((s, k, p), float('nan')):.0f} % attacked against {versus}")
    lines.append(f"- Time-Adaptive example, {ex['sequence']}, ε = {ex['eps']:g}: paper {paper}; here "
                 f"{'; '.join(parts) or NOT_RUN}.")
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
    """The section's opening: the citation, the system, how to read a cell, and what each analogue is."""
    c = ref["citation"]
    cite = f"{c['authors']}, \"{c['title']}\"" + "".join(f", {c[k]}" for k in ("venue", "year", "url") if c.get(k))
    lines = [f"Reference: {cite}; numbers from `advslam/data/paper_reference.yaml` (a copy of the offline assets' "
             f"`{ref.get('source', '?')}`, sha256 `{str(ref.get('source_sha256', '?'))[:16]}…`). The study attacked "
             f"{ref.get('system', 'its SLAM')}. A cell reads *paper · here*: the study's number on its sequence, "
             f"and this project's on the analogue named in the row (never the same sequence); \"{NOT_RUN}\" where "
             "this project has no run of that schedule and ε on the analogue. Where several SLAM profiles ran, "
             f"*here* lists them ({', '.join(PROFILES)}; `orbslam2` is the study's system class).", "",
             "The analogues:"]
    lines += [f"- {seq} → {a['label']}" for seq, a in ref["analogues"].items()]
    return lines


def text_lines(ref: dict) -> list[str]:
    """The study's statements in its text, quoted."""
    return ["The study's text states:", "", *[f"> {t}" + "  " for t in ref["text"]]]
