"""The report's **Findings**: one sentence per attack condition, built from the scraps, with the verdict rule.

Every run table the notebooks glue (:data:`RUN_SCRAPS`) is grouped by sequence and condition (eps, rate,
channel, front end...). In each group every attack (method x surrogate) is set against the random-sign noise
control of the same group: the control's mean with its 95 % t interval over seeds
(:func:`advslam.report.stats.mean_ci`).

Verdict rule: the project's one rule, :func:`advslam.report.stats.compare`. An attack that is one run (one
seed, or seeds that all repeat the same value: a deterministic attack) has an effect *beyond noise* when it
lies outside the control's 95 % prediction interval for one run; an attack over several seeds when Welch's 95 %
CI of the difference of the two means excludes 0. Above: ``larger than noise``; below: ``smaller than noise``;
else ``no effect beyond noise``, with the smallest effect the test had 80 % power to see. A control of one
seed, or whose seeds all give the same value (e.g. 0 % untracked), has no spread to judge by, so it gives no
verdict. The sentence templates live here; every number in them comes from a scrap, never from this file.

Schedule controls (:data:`SCHEDULE_CONTROLS`): an adaptive schedule is also set against the same attack on
frames (or boxes) drawn at random in the same number (or area), over seeds, by the same rule: does choosing
*which* frames to attack matter, beyond attacking as many?
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pandas as pd

from advslam.report import stats
from advslam.report.stats import Estimate, mean_ci

#: Run tables of the notebooks: scrap -> (schedule phrase, the columns that define one condition besides the
#: sequence). ``{column}`` in the phrase is filled from the group.
RUN_SCRAPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "quickstart": ("All-frames", ("eps",)),
    "all_frames": ("All-frames", ("eps",)),
    "rate": ("Frame-rate F = {rate}", ("eps", "rate")),
    "time_adaptive": ("Time-Adaptive", ("eps",)),
    "spatial": ("Spatially-Adaptive", ("eps",)),
    "targeted": ("All-frames, targeted", ("eps",)),
    "depth": ("All-frames, {modality} channel{depth_budget}", ("eps", "modality", "depth_sigma")),
    "transfer": ("All-frames, front end {features}", ("eps", "features")),
}
#: Metrics a finding states: column -> (name, unit, digits).
METRICS = {"ate_mean_origin_m": ("ATE", " m"), "untracked_pct": ("untracked", " %")}
CONTROL = "noise"
#: Adaptive schedule -> (its schedule control, the control's name in a sentence): the same attack on randomly
#: chosen frames of the same count / boxes of the same area (``advslam.attacks.schedules``).
SCHEDULE_CONTROLS = {"time": ("random", "random frames"), "spatial": ("spatial-random", "random boxes")}
#: Verdicts (the rule is :func:`verdict`).
BEYOND, BELOW, NONE, UNDECIDED = ("larger than noise", "smaller than noise", "no effect beyond noise",
                                  "no verdict (control of one seed: no spread)")
NO_SPREAD = "no verdict (the control's seeds all give the same value: no spread)"


def verdict(attack: list[float], control: list[float]) -> tuple[str, stats.Comparison]:
    """The words for :func:`advslam.report.stats.compare`'s verdict of ``attack``'s runs against ``control``'s,
    and the comparison itself (its interval and minimum detectable effect)."""
    cmp = stats.compare(attack, control)
    if cmp.verdict == stats.NO_VERDICT:
        return (UNDECIDED if len(control) < 2 else NO_SPREAD), cmp
    return {stats.LARGER: BEYOND, stats.SMALLER: BELOW, stats.NO_EFFECT: NONE}[cmp.verdict], cmp


@dataclass(frozen=True)
class Finding:
    notebook: str
    job: str
    sequence: str
    condition: str  #: e.g. "FGSM ε = 0.1, All-frames"
    metric: str
    attack: Estimate
    control: Estimate
    verdict: str
    attacked_pct: float | None = None
    control_name: str = CONTROL
    #: what the verdict read: the control's prediction interval for one run (one attacked run), else the CI of
    #: mean(attack) - mean(control); None without a verdict
    interval: Estimate | None = None
    #: the attack counted as one run (see :func:`advslam.report.stats.compare`)
    single: bool = False
    #: the smallest |attack - control| the verdict had 80 % power to see; None without a verdict
    mde: float | None = None

    @property
    def sentence(self) -> str:
        name, unit = METRICS[self.metric]
        a, c, i = self.attack, self.control, self.interval
        att = (f"{a.mean:.4g}{unit}" if a.n < 2 else
               f"{a.mean:.4g}{unit} (the same on all {a.n} seeds: one run)" if self.single else
               f"{a.mean:.4g} [{a.low:.4g}, {a.high:.4g}]{unit} ({a.n} seeds)")
        ctl = f"{c.mean:.4g}{unit} (1 seed)" if c.n < 2 else f"{c.mean:.4g} [{c.low:.4g}, {c.high:.4g}]{unit} ({c.n} seeds)"
        frames = f" with {self.attacked_pct:.0f} % of frames attacked" if self.attacked_pct is not None else ""
        spread = ("" if i is None else
                  f"; 95 % of its single runs fall in [{i.low:.4g}, {i.high:.4g}]{unit}" if self.single else
                  f"; attack − {self.control_name}: {i.mean:+.4g} [{i.low:+.4g}, {i.high:+.4g}]{unit}")
        if self.verdict == NONE and self.mde is not None:
            spread += f"; smallest effect it could have seen (80 % power): ±{self.mde:.3g}{unit}"
        verdict = self.verdict if self.control_name == CONTROL else self.verdict.replace(CONTROL, self.control_name)
        return (f"{self.condition}, {self.sequence}: {name} {att}{frames} against {self.control_name} {ctl}"
                f"{spread}: **{verdict}** (`{self.notebook}`)")


def _label(method: str, surrogate: str, eps: float, schedule: str) -> str:
    surrogate = str(surrogate)
    sur = (" (random weights)" if surrogate.startswith("random:") else
           "" if surrogate.startswith("tflite:") else f" ({surrogate})")
    return f"{method.upper()}{sur} ε = {eps:g}, {schedule}"


def _values(df: pd.DataFrame, metric: str) -> list[float]:
    return [float(v) for v in df[metric] if v is not None and pd.notna(v)]


def findings(results: dict) -> Iterator[Finding]:
    """Every finding of a loaded ``results.json``, in job order (see the module docstring)."""
    for job, entry in sorted(results["jobs"].items()):
        for scrap, (schedule, cond) in RUN_SCRAPS.items():
            rows = entry["scraps"].get(scrap)
            if not isinstance(rows, list) or not rows:
                continue
            df = pd.DataFrame(rows)
            if "method" not in df:  # a table of derived numbers (e.g. 09's transfer pivot), not of runs
                continue
            if "sequence" not in df:
                df["sequence"] = entry["scraps"].get("sequence", entry["parameters"].get("sequence", "?"))
            # the SLAM profile is a condition of every table that glues it (runs of two systems never pool)
            keys = ["sequence", *[c for c in (*cond, "profile") if c in df]]
            for group, g in df.groupby(keys, sort=False, dropna=False):
                at = dict(zip(keys, group if isinstance(group, tuple) else (group,)))
                sigma = at.get("depth_sigma")
                at["depth_budget"] = f" at {sigma:g} σ(z)" if isinstance(sigma, (int, float)) and pd.notna(sigma) else ""
                g = g.assign(**{c: g[c] if c in g else "" for c in ("surrogate", "schedule")})  # older scraps
                control = g[g["method"] == CONTROL]
                sched_controls = {c for c, _ in SCHEDULE_CONTROLS.values()}
                attacks = g[~g["method"].isin(["none", CONTROL]) & ~g["schedule"].isin(sched_controls)]
                if control.empty or attacks.empty:
                    continue
                for (method, sur, sched), a in attacks.groupby(["method", "surrogate", "schedule"], sort=False):
                    label = _label(method, sur, at.get("eps", a["eps"].iloc[0]), schedule.format(**at))
                    if at.get("modality") == "depth" and at["depth_budget"]:  # the RGB eps plays no part
                        label = label.replace(f" ε = {at['eps']:g},", "", 1)
                    if isinstance(at.get("profile"), str):
                        label += f", {at['profile']} profile"
                    controls = [(control, CONTROL)]
                    if sched in SCHEDULE_CONTROLS:
                        c_sched, c_name = SCHEDULE_CONTROLS[sched]
                        same = g[(g["method"] == method) & (g["surrogate"] == sur) & (g["schedule"] == c_sched)]
                        if not same.empty:
                            controls.append((same, c_name))
                    for ctl_rows, ctl_name in controls:
                        yield from _compare(entry["notebook"], job, at["sequence"], label, a, ctl_rows, ctl_name)


def _compare(notebook: str, job: str, sequence: str, label: str, a: pd.DataFrame, control: pd.DataFrame,
             control_name: str) -> Iterator[Finding]:
    for metric in METRICS:
        av, cv = _values(a, metric), _values(control, metric)
        if not av or not cv:
            continue
        if metric == "untracked_pct" and not any(av + cv):
            continue  # every run tracked every frame: the ATE finding says it all
        bounds = stats.PERCENT if metric == "untracked_pct" else stats.NON_NEGATIVE
        ctl, att = mean_ci(cv, bounds=bounds), mean_ci(av, bounds=bounds)
        frac = (100 * float(a["attacked_frac"].mean())
                if "attacked_frac" in a and a["attacked_frac"].notna().all()
                and float(a["attacked_frac"].mean()) < 1 else None)
        said, cmp = verdict(av, cv)
        yield Finding(notebook, job, sequence, label, metric, att, ctl, said, frac, control_name, cmp.interval,
                      cmp.single, cmp.mde)


def calibration_lines(found: list[Finding]) -> list[str]:
    """How to weigh the verdicts, from the verdicts themselves: with no effect, an attack lands outside the
    control's 95 % interval by scatter about 1 time in 20, as often below as above; and the random-weights
    surrogate (a control that carries no ImageNet attack) should collect no more "larger" than that. So the split
    between "larger" and "smaller than noise", and the random-weights count, say how much of the verdicts is
    scatter."""
    noise = [f for f in found if f.control_name == CONTROL and f.interval is not None]
    if not noise:
        return []
    larger, smaller = sum(f.verdict == BEYOND for f in noise), sum(f.verdict == BELOW for f in noise)
    rnd = [f for f in noise if "(random weights)" in f.condition]
    out = [f"**Calibration.** Against noise: {larger} × larger and {smaller} × smaller than noise of {len(noise)}."]
    if rnd:
        out.append(f"The random-weights surrogate, which carries no ImageNet attack, is called larger than noise "
                   f"{sum(f.verdict == BEYOND for f in rnd)} × of {len(rnd)}.")
    out.append("With no effect at all, about 1 verdict in 20 falls outside the 95 % interval by scatter, half of "
               "them below: where \"smaller\" is about as common as \"larger\", or the random-weights surrogate "
               "scores as often as the real one, read the verdicts as scatter, not as an effect of the attack.")
    return [" ".join(out), ""]


def findings_markdown(results: dict) -> list[str]:
    """The Findings section: the rule, then one bullet per finding and a count of the verdicts."""
    found = list(findings(results))
    lines = ["## Findings", "",
             "Each attack against the random-sign noise control of the same budget, schedule and sequence: "
             "the control's mean and 95 % t interval over its seeds. An attack of one run (or of seeds that all "
             "repeat one value) has an effect *beyond noise* when it lies outside the control's 95 % prediction "
             "interval for one run (the control's run-to-run spread); an attack over several seeds when Welch's "
             "95 % CI of the difference of the means excludes 0. A \"no effect\" states the smallest effect it "
             "had 80 % power to see. A control of one seed, or whose seeds all agree, has no spread and gives no "
             "verdict. "
             "Sentences and rule: `advslam/report/findings.py`; numbers: the scraps of the notebook named.", ""]
    verdicts = notebook_verdicts(results)
    if not found:
        return lines + ["_no attack with a noise control in these results_", "", *verdicts]
    counts = pd.Series([f.verdict for f in found]).value_counts()
    lines.append("Verdicts: " + ", ".join(f"{n} × {v}" for v, n in counts.items()) + f" (of {len(found)}).")
    lines.append("")
    lines += calibration_lines(found)
    lines += [f"- {f.sentence}" for f in found]
    return lines + ["", *verdicts]


#: Notebooks whose verdicts are not run-grid findings: each states its own, in its ``conclusion`` scrap, by
#: the rule of its module (``advslam.study.breakpoints.sentences``, ``advslam.study.whitebox.sentences``).
VERDICT_NOTEBOOKS = {"06_features": "what the attack does to the front end's keypoints and matches",
                     "10_breakpoints": "where tracking breaks (eps*), attack against noise",
                     "11_whitebox_transfer": "the white box against the transfer attacks",
                     "12_defenses": "input defenses against the transfer, white-box and adaptive attackers",
                     "13_blackbox": "black boxes that never touch the target's weights: feature-network transfer "
                                    "and universal perturbations",
                     "14_margin": "the margin hypothesis: the transfer attack against noise as the SLAM's margin varies"}


def notebook_verdicts(results: dict) -> list[str]:
    """The verdicts of :data:`VERDICT_NOTEBOOKS`, quoted from each job's ``conclusion`` scrap."""
    out = []
    for job, entry in sorted(results["jobs"].items()):
        what = VERDICT_NOTEBOOKS.get(entry["notebook"])
        said = entry["scraps"].get("conclusion")
        if what is None or not isinstance(said, list) or not said:
            continue
        out += [f"**{entry['notebook']}** (job `{job}`): {what}.", ""]
        out += [f"- {line} (`{entry['notebook']}`)" for line in said] + [""]
    return out
