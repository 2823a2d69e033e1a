"""Batch runs: every (notebook, parameters) job of a parameter file, executed by papermill as Dask tasks.

A parameter file (``params/*.yaml``) is::

    description: free text
    notebooks: notebooks          # where the notebooks live (default: notebooks/ beside params/)
    download: [fr1_desk, ...]     # TUM sequences ``--download`` fetches into data/ first (optional)
    defaults: {frames: 150, ...}  # given to every job whose notebook declares that parameter
    jobs:
      - notebook: 02_all_frames
        name: 02_all_frames_fr1_desk   # optional; default: the notebook name (+ "_2", ... if repeated)
        parameters: {sequence: fr1_desk}

Every parameter must be declared in the notebook's ``parameters`` cell (papermill's ``inspect_notebook``),
so a misspelt key is a :class:`ConfigError` before anything runs. Each job's executed notebook lands in
``<out>/notebooks/<name>.ipynb`` with the hash of (notebook source, parameters) in its metadata: a job
whose executed notebook exists with the same hash is skipped, so an interrupted batch resumes where it
stopped. Notebooks are executed into a temporary name and renamed on success, so a crash never leaves a
half-written notebook under the final name (a failed one is kept as ``<name>.failed.ipynb``). Notebooks
that declare ``figures_dir`` / ``runs_dir`` get ``<out>/figures/<name>`` / ``<out>/runs`` unless set. The scraps
the notebooks glue (scrapbook) are collected into ``<out>/results.csv`` and ``<out>/results.json``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from advslam.errors import ConfigError
from advslam.provenance import atomic_write_json, atomic_write_text, provenance, sha256_file, sha256_json

logger = logging.getLogger(__name__)

TOP_KEYS = {"description", "notebooks", "download", "defaults", "jobs"}
JOB_KEYS = {"notebook", "name", "parameters"}
KERNEL = "python3"
#: Key of this package's block in an executed notebook's metadata.
META_KEY = "advslam"


@dataclass
class Job:
    """One notebook execution."""

    name: str
    notebook: Path
    parameters: dict[str, Any]
    key: str = ""  #: sha256 of (notebook source, parameters)

    def output(self, out: Path) -> Path:
        return Path(out) / "notebooks" / f"{self.name}.ipynb"


@dataclass
class BatchConfig:
    path: Path
    description: str
    notebooks_dir: Path
    download: list[str]
    defaults: dict[str, Any]
    jobs: list[Job] = field(default_factory=list)


@dataclass
class JobResult:
    name: str
    status: str  #: "done", "skipped" or "failed"
    output: str
    seconds: float = 0.0
    error: str | None = None


def notebook_parameters(path: Path) -> dict[str, Any]:
    """The parameters a notebook declares in its ``parameters`` cell (name -> papermill's description)."""
    import papermill

    try:
        return dict(papermill.inspect_notebook(str(path)))
    except Exception as exc:  # papermill raises bare ValueError/JSON errors for unreadable notebooks
        raise ConfigError(f"{path}: cannot read its parameters cell ({exc})") from exc


def load_config(path: str | Path, out: str | Path = "reports") -> BatchConfig:
    """Read and validate a parameter file; jobs get their defaults, automatic parameters and hashes."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameter file {path} not found (see params/*.yaml)")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping with 'jobs' (and optional 'defaults'), got "
                          f"{type(doc).__name__}")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}; allowed: {sorted(TOP_KEYS)}")
    nb_dir = Path(doc.get("notebooks") or path.resolve().parent.parent / "notebooks")
    if not nb_dir.is_absolute():
        nb_dir = (path.resolve().parent.parent / nb_dir).resolve()
    defaults = doc.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f"{path}: 'defaults' must be a mapping of parameter -> value")
    download = doc.get("download") or []
    if not isinstance(download, list) or not all(isinstance(s, str) for s in download):
        raise ConfigError(f"{path}: 'download' must be a list of TUM sequence names (e.g. fr1_desk)")
    jobs_doc = doc.get("jobs")
    if not isinstance(jobs_doc, list) or not jobs_doc:
        raise ConfigError(f"{path}: 'jobs' must be a non-empty list of {{notebook, parameters}} entries")

    cfg = BatchConfig(path, str(doc.get("description", "")), nb_dir, download, defaults)
    available = sorted(p.stem for p in nb_dir.glob("*.ipynb"))
    declared_cache: dict[str, dict] = {}
    used_defaults: set[str] = set()
    names: dict[str, int] = {}
    for i, job in enumerate(jobs_doc):
        where = f"{path}: jobs[{i}]"
        if not isinstance(job, dict):
            raise ConfigError(f"{where}: expected a mapping with 'notebook' and 'parameters'")
        bad = set(job) - JOB_KEYS
        if bad:
            raise ConfigError(f"{where}: unknown key(s) {sorted(bad)}; allowed: {sorted(JOB_KEYS)}")
        nb = job.get("notebook")
        if not isinstance(nb, str) or not nb:
            raise ConfigError(f"{where}: 'notebook' is missing")
        stem = Path(nb).stem
        nb_path = nb_dir / f"{stem}.ipynb"
        if not nb_path.is_file():
            raise ConfigError(f"{where}: unknown notebook {nb!r}; available in {nb_dir}: {available}")
        if stem not in declared_cache:
            declared_cache[stem] = notebook_parameters(nb_path)
        declared = declared_cache[stem]
        params = job.get("parameters") or {}
        if not isinstance(params, dict):
            raise ConfigError(f"{where}: 'parameters' must be a mapping")
        bad = set(params) - set(declared)
        if bad:
            raise ConfigError(f"{where}: notebook {stem} has no parameter(s) {sorted(bad)}; "
                              f"its parameters cell declares {sorted(declared)}")
        name = str(job.get("name") or stem)
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:
            if job.get("name"):
                raise ConfigError(f"{where}: job name {name!r} is used twice")
            name = f"{name}_{names[name]}"
        merged = {k: v for k, v in defaults.items() if k in declared}
        used_defaults |= set(merged)
        merged.update(params)
        auto = {"figures_dir": str(Path(out) / "figures" / name), "runs_dir": str(Path(out) / "runs")}
        merged.update({k: v for k, v in auto.items() if k in declared and k not in merged})
        key = sha256_json({"notebook": sha256_file(nb_path), "parameters": merged})
        cfg.jobs.append(Job(name, nb_path, merged, key))
    unused = set(defaults) - used_defaults
    if unused:
        raise ConfigError(f"{path}: default(s) {sorted(unused)} are declared by none of the jobs' notebooks "
                          "(misspelt?)")
    return cfg


def finished_key(path: Path) -> str | None:
    """The parameter hash stored in an executed notebook, or None if it is absent or unreadable."""
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text()).get("metadata", {})
    except (OSError, json.JSONDecodeError):
        return None
    return meta.get(META_KEY, {}).get("params_sha256")


#: Thread-pool sizes a notebook kernel inherits (torch/OpenMP, BLAS, OpenCV).
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


@contextlib.contextmanager
def _thread_env(threads: int | None):
    """The kernel's thread pools sized to this job's share of the machine: N jobs each spinning up
    all-core OpenMP pools on the same cores run several times slower than the same jobs one after another."""
    if threads is None:
        yield
        return
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: str(threads) for k in THREAD_ENV})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def execute_job(job: Job, out: str | Path, cwd: str | Path, force: bool = False,
                threads: int | None = None) -> JobResult:
    """Execute one job with papermill (a Dask task; also callable directly), its kernel limited to
    ``threads`` threads per pool when given. Never raises for a failing notebook: the failure is returned,
    so one broken job does not stop the others."""
    import nbformat
    import papermill

    out = Path(out)
    final = job.output(out)
    if not force and finished_key(final) == job.key:
        return JobResult(job.name, "skipped", str(final))
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.stem}.{os.getpid()}.partial.ipynb")
    failed = final.with_name(f"{final.stem}.failed.ipynb")
    t0 = time.perf_counter()
    try:
        with _thread_env(threads):
            papermill.execute_notebook(str(job.notebook), str(tmp), parameters=job.parameters,
                                       kernel_name=KERNEL, cwd=str(cwd), progress_bar=False, log_output=False)
        nb = nbformat.read(str(tmp), as_version=4)
        nb.metadata[META_KEY] = {"params_sha256": job.key, "job": job.name,
                                 "notebook": job.notebook.name, "parameters": job.parameters}
        atomic_write_text(final, nbformat.writes(nb))
        failed.unlink(missing_ok=True)
        return JobResult(job.name, "done", str(final), time.perf_counter() - t0)
    except Exception as exc:  # PapermillExecutionError, a dead kernel, ...: reported, not raised
        if tmp.is_file():
            os.replace(tmp, failed)
        msg = str(exc).strip().splitlines()
        logger.error("job %s failed: %s", job.name, msg[-1] if msg else type(exc).__name__)
        return JobResult(job.name, "failed", str(failed), time.perf_counter() - t0,
                         error="".join(traceback.format_exception_only(type(exc), exc)).strip()[-4000:])
    finally:
        tmp.unlink(missing_ok=True)


def _clean_partials(out: Path) -> None:
    """Remove temporary notebooks a killed batch left behind (they are never read)."""
    for p in (out / "notebooks").glob(".*.partial.ipynb"):
        p.unlink(missing_ok=True)


def run_jobs(jobs: list[Job], out: str | Path, *, scheduler: str | None = None, workers: int = 1,
             cwd: str | Path | None = None, force: bool = False, progress: bool = True,
             on_result: Callable[[JobResult], None] | None = None) -> list[JobResult]:
    """Execute jobs as Dask tasks: on a ``LocalCluster`` of ``workers`` single-threaded processes, or on
    the running cluster at ``scheduler`` (workers must see the same checkout and data paths).
    ``workers=0`` runs them one after the other in this process (debugging)."""
    from tqdm.auto import tqdm

    out = Path(out).resolve()
    cwd = str(Path(cwd or os.getcwd()).resolve())
    (out / "notebooks").mkdir(parents=True, exist_ok=True)
    _clean_partials(out)
    results: list[JobResult] = []
    bar = tqdm(total=len(jobs), desc="notebooks", unit="job", disable=not progress)

    def done(res: JobResult) -> None:
        results.append(res)
        bar.update(1)
        bar.set_postfix_str(f"{res.name}: {res.status}")
        logger.info("%s: %s (%.0f s)", res.name, res.status, res.seconds)
        if on_result is not None:
            on_result(res)

    try:
        if scheduler is None and workers == 0:
            for job in jobs:
                done(execute_job(job, out, cwd, force))
            return results
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        # A local cluster shares this machine's cores among its workers; a remote one's workers are sized by
        # whoever started them (`dask worker --nworkers`, and OMP_NUM_THREADS in their environment).
        threads = None if scheduler is not None else max(1, len(os.sched_getaffinity(0)) // max(1, int(workers)))
        if scheduler is None:
            # One thread per process: the notebooks run torch and a Jupyter kernel, not GIL-free numpy.
            cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        client = Client(scheduler or cluster)
        try:
            futures = [client.submit(execute_job, job, out, cwd, force, threads,
                                     key=f"nb-{job.name}-{job.key[:12]}", pure=False) for job in jobs]
            for fut in as_completed(futures):
                done(fut.result())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
    finally:
        bar.close()


def collect_results(jobs: Iterable[Job], out: str | Path) -> dict:
    """Read every finished job's scraps into ``<out>/results.json`` (nested) and ``results.csv`` (one row
    per job and scrap; non-scalar values as JSON)."""
    import pandas as pd
    import scrapbook as sb

    out = Path(out)
    table: dict[str, Any] = {}
    rows = []
    for job in jobs:
        path = job.output(out)
        if finished_key(path) != job.key:
            continue
        scraps = {name: scrap.data for name, scrap in sb.read_notebook(str(path)).scraps.items()}
        table[job.name] = {"notebook": job.notebook.stem, "parameters": job.parameters,
                           "params_sha256": job.key, "executed": str(path), "scraps": scraps}
        for name, value in scraps.items():
            scalar = isinstance(value, (int, float, str, bool)) or value is None
            rows.append({"job": job.name, "notebook": job.notebook.stem, "scrap": name,
                         "value": value if scalar else json.dumps(value, default=str)})
    atomic_write_json(out / "results.json", {"jobs": table, "provenance": provenance()})
    df = pd.DataFrame(rows, columns=["job", "notebook", "scrap", "value"])
    atomic_write_text(out / "results.csv", df.to_csv(index=False))
    return table


def download_sequences(names: Iterable[str], data_dir: str | Path) -> list[Path]:
    """Fetch the TUM sequences a parameter file lists (already present ones are kept)."""
    from advslam.data.download import download_tum

    return [download_tum(name, data_dir) for name in names]


def run_batch(params: str | Path, out: str | Path = "reports", *, scheduler: str | None = None,
              workers: int = 1, download: bool = False, data_dir: str | Path = "data", force: bool = False,
              progress: bool = True, only: Iterable[str] | None = None,
              cwd: str | Path | None = None) -> list[JobResult]:
    """``advslam batch``: validate, (download), execute the jobs, collect the scraps; returns the results.
    Notebooks run in ``cwd`` (default: the current directory), which relative parameters refer to."""
    cfg = load_config(params, out)
    if download and cfg.download:
        download_sequences(cfg.download, data_dir)
    jobs = cfg.jobs
    if only:
        wanted = set(only)
        jobs = [j for j in jobs if j.name in wanted or j.notebook.stem in wanted]
        if not jobs:
            raise ConfigError(f"--only {sorted(wanted)} matches no job of {cfg.path}; jobs: "
                              f"{[j.name for j in cfg.jobs]}")
    results = run_jobs(jobs, out, scheduler=scheduler, workers=workers, cwd=cwd, force=force, progress=progress)
    collect_results(cfg.jobs, out)
    atomic_write_json(Path(out) / "batch.json",
                      {"params_file": str(cfg.path), "params_sha256": sha256_file(cfg.path),
                       "jobs": [asdict(r) for r in sorted(results, key=lambda r: r.name)]})
    return results
