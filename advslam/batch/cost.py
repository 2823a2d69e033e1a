"""What a batch will cost on this machine, before it runs: ``advslam batch PARAMS --dry-run``.

The model is the sum of what the study's runs are made of, each measured here once (the calibration):

- a clean SLAM run of ``n`` frames costs ``a + b n`` seconds for its front end and profile (two short clean runs,
  4 and 12 frames of the plan's first real sequence, give ``a`` and ``b``);
- an attacked frame adds the attack's own work (a noise run's excess over the clean run, per frame);
- a surrogate gradient costs what an FGSM run from that surrogate adds to the clean run per frame (one gradient
  a frame, beside the SLAM as in every attacked run), and loading the surrogate is paid once per attacked run;
- a notebook pays a start-up: a papermill kernel that imports what the study's notebooks import
  (:data:`KERNEL_IMPORTS`) and makes its first run (what a first run pays once: the code version, weights,
  hashes), timed once, less that run's warm cost.

Runs and gradients that an earlier job already made are free (the run cache and the bank: :mod:`.plan` names
them as those caches do). A job's seconds are predicted in the file's order; the batch's wall time is that of
list scheduling onto ``--workers`` processes (what the runner does: the next job goes to the first free
worker), with each worker measured at the threads the runner gives it (the machine's cores / workers).

Calibrations are cached per machine (numerics fingerprint), threads, device and code version, so a second
dry run is instant; ``--calibrate`` measures again.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from advslam.batch.plan import JobPlan, PlannedRun, unique

#: What a notebook kernel imports before its first run (the calibration's start-up notebook executes these).
KERNEL_IMPORTS = ("matplotlib.pyplot", "torch", "advslam.study.notebook", "advslam.report.figures",
                  "advslam.study.experiment")
#: Calibration run lengths (frames): two points of the a + b n line.
SHORT, LONG = 4, 12


def kernel_start_s(seq_dir: Path, features: str, profile: str, out: Path) -> float:
    """Seconds papermill takes to execute a notebook that imports :data:`KERNEL_IMPORTS` and makes one clean
    3-frame run (a kernel's first run pays what later ones do not: the code version, the front end's weights,
    the first hashes of the frames)."""
    import nbformat
    import papermill

    from advslam.batch.runner import KERNEL

    code = "\n".join([*(f"import {m}" for m in KERNEL_IMPORTS),
                      "from advslam.attacks.config import AttackConfig",
                      f"advslam.study.experiment.run_experiment({str(seq_dir)!r}, AttackConfig(), {str(out)!r}, "
                      f"features={features!r}, max_frames=3, slam_overrides={{'profile': {profile!r}}}, "
                      "progress=False, force=True)"])
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)])
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "start.ipynb"
        nbformat.write(nb, src)
        t = time.perf_counter()
        papermill.execute_notebook(str(src), str(Path(tmp) / "out.ipynb"), kernel_name=KERNEL, progress_bar=False,
                                   log_output=False)
        return time.perf_counter() - t


@dataclass
class Calibration:
    """Measured unit costs (seconds) on one machine at one thread count."""

    threads: int
    device: str
    job_s: float | None = None  #: a notebook's start-up: kernel, imports, what its first run pays once
    run: dict[str, list[float]] = field(default_factory=dict)  #: "features/profile" -> [a, b]
    attack_frame_s: float | None = None
    surrogate: dict[str, list[float]] = field(default_factory=dict)  #: "spec@resolution" -> [load_s, pass_s]

    @staticmethod
    def run_key(features: str, profile: str) -> str:
        return f"{features}/{profile}"

    @staticmethod
    def surrogate_key(spec: str, resolution: str) -> str:
        return f"{spec}@{resolution}"

    def run_s(self, features: str, profile: str, frames: int) -> float:
        a, b = self.run[self.run_key(features, profile)]
        return a + b * frames

    def frame_s(self, features: str, profile: str = "full") -> float:
        return self.run[self.run_key(features, profile)][1]

    def gradient_s(self, spec: str, resolution: str) -> float:
        return self.surrogate[self.surrogate_key(spec, resolution)][1]

    def load_s(self, spec: str, resolution: str) -> float:
        return self.surrogate[self.surrogate_key(spec, resolution)][0]


def _cache_file(threads: int, device: str) -> Path:
    from advslam.core.paths import cache_dir
    from advslam.core.provenance import numerics_fingerprint
    from advslam.core.runkey import code_version

    return cache_dir() / "cost" / f"{numerics_fingerprint()}-{code_version()[:12]}-t{threads}-{device}.json"


def load_calibration(threads: int, device: str) -> Calibration:
    path = _cache_file(threads, device)
    try:
        return Calibration(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError):
        return Calibration(threads, device)


def save_calibration(cal: Calibration) -> None:
    import dataclasses

    from advslam.core.provenance import atomic_write_json

    path = _cache_file(cal.threads, cal.device)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, dataclasses.asdict(cal))


def calibrate(plans: Sequence[JobPlan], cal: Calibration, sequence: Callable[[], Path],
              log: Callable[[str], None] = print) -> Calibration:
    """Measure every unit cost the plans need and ``cal`` lacks, on the sequence ``sequence()`` names (a real
    one when there is one), in this process at ``cal.threads`` threads."""
    from advslam.attacks.config import AttackConfig
    from advslam.attacks.surrogates import load_surrogate
    from advslam.batch.runner import _thread_env, environ
    from advslam.slam.feature_cache import ENV as FEATURE_CACHE_ENV
    from advslam.study.experiment import run_experiment

    runs = [r for p in plans for r in p.runs]
    wanted_runs = {(r.features, r.profile) for r in runs} | {(fe, "full") for p in plans for fe in p.extra_features}
    # Jobs without runs (01_perturbations) still start a kernel: its first run is the cheapest front end's.
    wanted_runs = wanted_runs or {("orb", "full")}
    wanted_sur = {(r.attack.surrogate, r.attack.resolution) for r in runs if r.attack.needs_surrogate}
    wanted_sur |= {k for p in plans for k in p.extra_gradients}
    missing_runs = sorted(k for k in wanted_runs if cal.run_key(*k) not in cal.run)
    missing_sur = sorted(k for k in wanted_sur if cal.surrogate_key(*k) not in cal.surrogate)
    need_attack = cal.attack_frame_s is None and any(r.attack.method != "none" for r in runs)
    if not (missing_runs or missing_sur or need_attack or cal.job_s is None):
        return cal
    seq_dir = sequence()
    log(f"calibrating on {Path(seq_dir).name} ({cal.threads} thread(s), {cal.device})")
    # The reference run the attacked and kernel measurements stand beside: the front end and profile that track
    # the most frames (a slow one, e.g. ALIKED at ~1 s a frame, would bury a 0.1 s gradient in its own scatter).
    tracked: dict[tuple[str, str], int] = {}
    for r in runs:
        tracked[(r.features, r.profile)] = tracked.get((r.features, r.profile), 0) + r.frames
    fe0, profile0 = max(sorted(wanted_runs), key=lambda k: tracked.get(k, 0))
    # Cold: nothing read back from earlier runs, and no front-end features shared between the calibration's
    # runs (they track the same first frames, so the feature cache would make the later ones look free).
    with _thread_env(cal.threads), tempfile.TemporaryDirectory() as tmp, \
            environ({"ADVSLAM_CACHE": str(Path(tmp) / "cache"), FEATURE_CACHE_ENV: "0"}):

        def timed(attack: AttackConfig, fe: str, profile: str, n: int, tag: str) -> float:
            t = time.perf_counter()
            run_experiment(seq_dir, attack, Path(tmp) / f"{tag}-{fe}-{profile}-{n}", features=fe, max_frames=n,
                           slam_overrides={"profile": profile}, progress=False, force=True)
            return time.perf_counter() - t

        for fe, profile in missing_runs:
            log(f"calibrating: clean runs, {fe} front end, {profile} profile")
            timed(AttackConfig(), fe, profile, 3, "warm-up")  # weights and imports loaded once, outside the line
            short, long = (timed(AttackConfig(), fe, profile, n, "clean") for n in (SHORT, LONG))
            b = max((long - short) / (LONG - SHORT), 0.0)
            cal.run[cal.run_key(fe, profile)] = [max(short - b * SHORT, 0.0), b]
        if need_attack:
            log("calibrating: an attacked frame's own work (noise beside clean)")
            noise = timed(AttackConfig(method="noise", eps=0.1, seed=0), fe0, profile0, LONG, "noise")
            cal.attack_frame_s = max((noise - cal.run_s(fe0, profile0, LONG)) / LONG, 0.0)
        if cal.job_s is None:
            log("calibrating: a notebook kernel's start-up and first run")
            start = kernel_start_s(seq_dir, fe0, profile0, Path(tmp) / "kernel-start")
            cal.job_s = max(start - cal.run_s(fe0, profile0, 3), 0.0)
        for spec, resolution in missing_sur:
            log(f"calibrating: surrogate {spec} at {resolution} resolution (an FGSM run beside the clean one)")
            t = time.perf_counter()
            load_surrogate(spec, resolution=resolution, device=cal.device)
            load_s = time.perf_counter() - t
            # Inside a run, not alone: the gradient shares the cores with the SLAM running a frame ahead, which
            # measured 2-3x slower per pass than the surrogate on an idle machine.
            wall = timed(AttackConfig(method="fgsm", surrogate=spec, resolution=resolution, eps=0.1), fe0, profile0,
                         LONG, "fgsm")
            extra = wall - cal.run_s(fe0, profile0, LONG) - LONG * (cal.attack_frame_s or 0.0) - load_s
            cal.surrogate[cal.surrogate_key(spec, resolution)] = [load_s, max(extra / LONG, 0.0)]
    return cal


@dataclass
class JobCost:
    name: str
    runs: int  #: runs the job asks for
    new_runs: int  #: of which no earlier job made
    frames: int  #: frames the new runs track
    attacked: int  #: attacked frames of the new runs
    gradients: int  #: surrogate gradients no earlier job computed
    seconds: float
    gradient_seconds: float
    notes: list[str]


def predict(plans: Sequence[JobPlan], cal: Calibration) -> list[JobCost]:
    """Each job's predicted seconds, in the file's order, runs and gradients an earlier job made counted free."""
    done_runs: set[PlannedRun] = set()
    done_grads: set[tuple] = set()
    out = []
    for p in plans:
        new = [r for r in unique(p.runs) if r not in done_runs]
        done_runs |= set(new)
        seconds, grad_s, grads, attacked = cal.job_s or 0.0, 0.0, 0, 0
        for r in new:
            seconds += cal.run_s(r.features, r.profile, r.frames)
            n_att = len(r.attacked_frames())
            attacked += n_att
            seconds += n_att * (cal.attack_frame_s or 0.0)
            if r.attack.needs_surrogate:
                seconds += cal.load_s(r.attack.surrogate, r.attack.resolution)
                keys = r.gradient_keys() - done_grads
                done_grads |= keys
                g = len(keys) * r.gradients_per_key
                grads += g
                grad_s += g * cal.gradient_s(r.attack.surrogate, r.attack.resolution)
        for (spec, resolution), n in p.extra_gradients.items():
            grads += n
            grad_s += n * cal.gradient_s(spec, resolution) + cal.load_s(spec, resolution)
        for fe, n in p.extra_features.items():
            seconds += n * cal.frame_s(fe)
        out.append(JobCost(p.name, len(p.runs), len(new), sum(r.frames for r in new), attacked, grads,
                           seconds + grad_s, grad_s, list(p.notes)))
    return out


def makespan(seconds: Sequence[float], workers: int) -> float:
    """Wall time of list scheduling jobs, in order, onto ``workers`` workers (each next job to the first free)."""
    free = [0.0] * max(1, workers)
    for s in seconds:
        i = min(range(len(free)), key=free.__getitem__)
        free[i] += s
    return max(free)


def measured_seconds(out: Path, params: str | Path) -> tuple[dict[str, float], str | None]:
    """Each finished job's measured seconds in ``out``'s batch record when that batch ran the parameter file of
    the same name (another file's jobs of the same name ran other parameters), and the commit it ran at."""
    try:
        rec = json.loads((Path(out) / "batch.json").read_text())
    except (OSError, ValueError):
        return {}, None
    if Path(str(rec.get("params_file", ""))).name != Path(params).name:
        return {}, None
    return ({j["name"]: float(j["seconds"]) for j in rec.get("jobs", []) if j.get("status") == "done"
             and j.get("seconds") is not None}, rec.get("git_sha"))


def _calibration_sequence(plans: Sequence[JobPlan], data_dir: str | Path) -> Path:
    """The first real sequence on disk the plans run on (unit costs depend on the images), else the synthetic."""
    from advslam.errors import DataError
    from advslam.study.notebook import resolve_sequence

    for spec in dict.fromkeys(r.sequence for p in plans for r in p.runs):
        if spec == "synthetic":
            continue
        try:
            return resolve_sequence(spec, None, data_dir)
        except DataError:
            continue
    return resolve_sequence("synthetic", 2 * LONG)


def dry_run(params: str | Path, out: str | Path = "reports", *, workers: int = 1, data_dir: str | Path = "data",
            notebooks: str | Path | None = None, only: Sequence[str] | None = None, device: str | None = None,
            recalibrate: bool = False, log: Callable[[str], None] = print) -> dict:
    """Plan every job of a parameter file, price it on this machine (gradients on ``device``, default the file's,
    else ``auto``), print the table; returns the numbers."""

    from advslam.batch.params import load_config
    from advslam.batch.plan import gradient_count, plan_job
    from advslam.batch.runner import select_jobs
    from advslam.core.provenance import cpu_model

    import logging

    logging.getLogger("papermill").setLevel(logging.WARNING)  # one "Input Notebook" line per parameters cell read
    from advslam.attacks.surrogates import check_device

    cfg = load_config(params, out, notebooks, {"device": device} if device else None)
    jobs = select_jobs(cfg.jobs, only, cfg.path)
    device = str(check_device(device or cfg.defaults.get("device", "auto")))
    plans = [plan_job(j.name, j.notebook, j.parameters, data_dir) for j in jobs]
    cores = len(os.sched_getaffinity(0))
    threads = max(1, cores // max(1, workers))
    cal = Calibration(threads, device) if recalibrate else load_calibration(threads, device)
    cal = calibrate(plans, cal, lambda: _calibration_sequence(plans, data_dir), log)
    save_calibration(cal)
    costs = predict(plans, cal)
    measured, measured_sha = measured_seconds(Path(out), params)
    seconds = [c.seconds for c in costs]
    wall = makespan(seconds, workers)
    free = makespan([c.seconds - c.gradient_seconds for c in costs], workers)
    all_runs = [r for p in plans for r in p.runs]
    summary = {"params": str(params), "workers": workers, "threads_per_worker": threads, "device": device,
               "cpu": cpu_model(), "cores": cores, "jobs": len(jobs), "runs": len(unique(all_runs)),
               "gradients": gradient_count(all_runs), "notebook_s": sum(seconds), "wall_s": wall,
               "wall_s_gradients_free": free,
               "cluster_wall_s": {k: makespan(seconds, k) for k in (4, 16)},
               "per_job": [{"name": c.name, "runs": c.runs, "new_runs": c.new_runs, "frames": c.frames,
                            "attacked_frames": c.attacked, "gradients": c.gradients, "predicted_s": c.seconds,
                            "measured_s": measured.get(c.name)} for c in costs]}
    head = (f"{'job':34s} {'runs':>5s} {'new':>5s} {'frames':>7s} {'attacked':>8s} {'gradients':>9s} "
            f"{'predicted':>10s} {'measured':>9s}")
    lines = [f"{params}: {len(jobs)} jobs on this machine ({cores} cores, {cpu_model()}), --workers {workers}: "
             f"{threads} thread(s) each, gradients on {device}", head, "-" * len(head)]
    for c in costs:
        m = measured.get(c.name)
        lines.append(f"{c.name[:34]:34s} {c.runs:5d} {c.new_runs:5d} {c.frames:7d} {c.attacked:8d} {c.gradients:9d} "
                     f"{_minutes(c.seconds):>10s} {_minutes(m) if m is not None else '':>9s}")
    lines.append("-" * len(head))
    lines.append(f"{summary['runs']} runs, {summary['gradients']} gradients; notebook time "
                 f"{_minutes(sum(seconds))}; wall time with --workers {workers}: {_minutes(wall)}")
    lines.append(f"with gradients free (the limit of a fast GPU): {_minutes(free)}; on a Dask cluster of 4 / 16 "
                 f"workers as fast as these: {_minutes(summary['cluster_wall_s'][4])} / "
                 f"{_minutes(summary['cluster_wall_s'][16])}")
    if measured:
        both = [(c.seconds, measured[c.name]) for c in costs if c.name in measured]
        lines.append(f"measured: the batch record in {out}/batch.json (commit {str(measured_sha)[:7]}, perhaps "
                     f"another machine and code): {len(both)} jobs, predicted / measured "
                     f"{sum(p for p, _ in both) / max(sum(m for _, m in both), 1e-9):.2f} in total")
    notes = dict.fromkeys(n for c in costs for n in c.notes)
    lines += [f"note: {n}" for n in notes]
    for line in lines:
        log(line)
    return summary


def _minutes(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 5400 else f"{seconds / 60:.1f} min"
