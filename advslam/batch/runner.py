"""Batch runs: every (notebook, parameters) job of a parameter file, executed by papermill as Dask tasks.

The parameter file is read and checked by :mod:`advslam.batch.params` before any job runs. Each job's executed
notebook lands in ``<out>/notebooks/<name>.ipynb`` with the hash of (notebook source, parameters, package version)
in its metadata: a job whose executed notebook exists with the same hash is skipped, so an interrupted batch
resumes where it stopped, while a change to the package's code (:func:`advslam.core.runkey.package_version`: every
module, comments and docstrings aside, and the numerical libraries' versions) executes every job again instead of
keeping notebooks whose numbers the new code would not give. Notebooks are executed into a temporary name and
renamed on success, so a crash never leaves a half-written notebook under the final name (a failed one is kept as
``<name>.failed.ipynb``). Notebooks that declare ``figures_dir`` / ``runs_dir`` get ``<out>/figures/<name>`` /
``<out>/runs`` unless set. The scraps the notebooks glue (scrapbook) are collected into ``<out>/results.csv`` and
``<out>/results.json``.

Faults end in a result, not a traceback: a job whose Dask worker died more often than the scheduler allows
(``distributed.scheduler.allowed-failures``) is recorded as failed with a one-line reason and the other jobs go
on; jobs that ran after a worker death report their retries; a cluster without workers is reported and, after
``no_workers_timeout``, its waiting jobs fail; an unreachable ``--scheduler`` is one :class:`ConfigError` after a
short connect timeout. ``results.*`` and ``batch.json`` are written for the jobs that finished even when the
batch itself is interrupted.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from advslam.errors import ConfigError
from advslam.core.provenance import atomic_write_json, atomic_write_text, git_sha, provenance, sha256_file
from advslam.batch.params import Job, load_config

logger = logging.getLogger(__name__)

KERNEL = "python3"
#: Key of this package's block in an executed notebook's metadata.
META_KEY = "advslam"
#: Seconds to wait for a --scheduler to answer (Dask's own default is 30 s).
CONNECT_TIMEOUT_S = 10.0
#: With no worker connected for this long, the batch says so (and goes on waiting for one) ...
NO_WORKERS_WARN_S = 10.0
#: ... and after this long (default), the jobs still waiting fail.
NO_WORKERS_TIMEOUT_S = 600.0
#: How often the batch looks at the cluster while no job finishes (seconds).
POLL_S = 1.0
#: distributed.deploy.lost-worker-timeout on the batch's own LocalCluster (seconds). Its nannies restart a
#: dead worker; the cluster's own timer (15 s by default) closes a nanny when no worker of its name is
#: registered that long after *a* death, and the timer of a first death fires while the worker that replaced
#: it has died too and the next one is starting: the nanny closes, killing the job its new worker then runs.
LOST_WORKER_TIMEOUT_S = 86400.0


@dataclass
class JobResult:
    name: str
    status: str  #: "done", "skipped" or "failed"
    output: str
    seconds: float = 0.0
    error: str | None = None
    retries: int = 0  #: attempts that died with their worker before this one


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
def environ(values: dict[str, str]):
    """``os.environ`` with ``values`` set for the block, then each variable as it was (unset if it was)."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _thread_env(threads: int | None):
    """The kernel's thread pools sized to this job's share of the machine: N jobs each spinning up
    all-core OpenMP pools on the same cores run several times slower than the same jobs one after another."""
    return environ({} if threads is None else {k: str(threads) for k in THREAD_ENV})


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
    retries = _start_attempt(job, out)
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
        return JobResult(job.name, "done", str(final), time.perf_counter() - t0, retries=retries)
    except Exception as exc:  # PapermillExecutionError, a dead kernel, ...: reported, not raised
        if tmp.is_file():
            os.replace(tmp, failed)
        msg = str(exc).strip().splitlines()
        logger.error("job %s failed: %s", job.name, msg[-1] if msg else type(exc).__name__)
        return JobResult(job.name, "failed", str(failed), time.perf_counter() - t0,
                         error="".join(traceback.format_exception_only(type(exc), exc)).strip()[-4000:],
                         retries=retries)
    finally:
        tmp.unlink(missing_ok=True)
        _attempts_file(job, out).unlink(missing_ok=True)


def _attempts_file(job: Job, out: Path) -> Path:
    return job.output(out).with_name(f".{job.name}.attempts")


def _start_attempt(job: Job, out: Path) -> int:
    """Count this attempt in ``.NAME.attempts`` and return how many came before it. The file outlives an
    attempt only when its worker died (it is removed however the attempt ends otherwise), so this counts Dask's
    retries; the scheduler keeps its own count, but not in public API. A retry removes the dead attempt's
    partial notebook."""
    marker = _attempts_file(job, out)
    try:
        before = int(marker.read_text())
    except (OSError, ValueError):
        before = 0
    atomic_write_text(marker, str(before + 1))
    if before:
        logger.warning("job %s: attempt %d (the worker running the previous one died)", job.name, before + 1)
        _clean_partials(Path(out), job.name, attempts=False)
    return before


def _clean_partials(out: Path, name: str | None = None, attempts: bool = True) -> None:
    """Remove the temporary notebooks (and, with ``attempts``, the attempt counts) that killed jobs or a killed
    batch left behind: of job ``name``, or of every job. They are never read."""
    kinds = r"\d+\.partial\.ipynb" + (r"|attempts" if attempts else "")
    pattern = re.compile(rf"\.{re.escape(name) if name else '.+'}\.(?:{kinds})")
    notebooks = Path(out) / "notebooks"
    if notebooks.is_dir():
        for p in notebooks.iterdir():
            if pattern.fullmatch(p.name):
                p.unlink(missing_ok=True)


def check_options(out: str | Path, workers: int) -> None:
    """Reject batch options that cannot work, before anything is created."""
    if int(workers) < 0:
        raise ConfigError(f"--workers {workers}: must be 0 (run the jobs one after another in this process) or "
                          "a number of local worker processes")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a directory; name a directory for the executed "
                          "notebooks and results")


def _connect(address, connect_timeout: float, shown: str):
    """A Dask client of the scheduler at ``address`` (or a LocalCluster), or one ConfigError."""
    from dask.distributed import Client

    try:
        return Client(address, timeout=connect_timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {shown} within {connect_timeout:g} s ({exc}); "
                          f"start one (`dask scheduler`, then `dask worker {shown}`), fix --scheduler, or leave "
                          "it out to run on a local cluster") from exc


def _lost_job(job: Job, out: Path, exc: BaseException) -> JobResult:
    """The result of a job whose Dask task ended without a result of its own (its workers died, ...)."""
    from dask.distributed import KilledWorker

    _clean_partials(out, job.name)
    if isinstance(exc, KilledWorker):
        tries = exc.allowed_failures + 1
        error = (f"KilledWorker: the Dask worker running it died {tries} time(s) (out of memory? a crash in "
                 "native code?); see the worker's log, or raise distributed.scheduler.allowed-failures")
        retries = exc.allowed_failures
    else:
        error = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else 'no message'}"
        retries = 0
    logger.error("job %s failed: %s", job.name, error)
    return JobResult(job.name, "failed", str(job.output(out)), error=error, retries=retries)


def run_jobs(jobs: list[Job], out: str | Path, *, scheduler: str | None = None, workers: int = 1,
             cwd: str | Path | None = None, force: bool = False, progress: bool = True,
             on_result: Callable[[JobResult], None] | None = None, connect_timeout: float = CONNECT_TIMEOUT_S,
             no_workers_timeout: float | None = NO_WORKERS_TIMEOUT_S) -> list[JobResult]:
    """Execute jobs as Dask tasks: on a ``LocalCluster`` of ``workers`` single-threaded processes, or on
    the running cluster at ``scheduler`` (workers must see the same checkout and data paths).
    ``workers=0`` runs them one after the other in this process (debugging). Every job gets a result, also
    when its workers died; jobs still waiting after ``no_workers_timeout`` seconds without any worker fail
    (None: wait for workers forever)."""
    from tqdm.auto import tqdm

    check_options(out, workers)
    out = Path(out).resolve()
    cwd = str(Path(cwd or os.getcwd()).resolve())
    results: list[JobResult] = []

    def done(res: JobResult) -> None:
        results.append(res)
        bar.update(1)
        bar.set_postfix_str(f"{res.name}: {res.status}")
        if res.retries:
            logger.warning("%s: %s after %d retr%s (its worker died)", res.name, res.status, res.retries,
                           "y" if res.retries == 1 else "ies")
        logger.info("%s: %s (%.0f s)", res.name, res.status, res.seconds)
        if on_result is not None:
            on_result(res)

    if scheduler is None and workers == 0:
        (out / "notebooks").mkdir(parents=True, exist_ok=True)
        _clean_partials(out)
        with tqdm(total=len(jobs), desc="notebooks", unit="job", disable=not progress) as bar:
            for job in jobs:
                done(execute_job(job, out, cwd, force))
        return results

    from dask.distributed import LocalCluster, wait

    cluster = None
    own = contextlib.ExitStack()  # our own cluster and its Dask settings: closed last in, first out
    # A local cluster shares this machine's cores among its workers; a remote one's workers are sized by
    # whoever started them (`dask worker --nworkers`, and OMP_NUM_THREADS in their environment).
    threads = None if scheduler is not None else max(1, len(os.sched_getaffinity(0)) // max(1, int(workers)))
    if scheduler is None:
        import dask

        own.enter_context(dask.config.set(
            {"distributed.deploy.lost-worker-timeout": f"{LOST_WORKER_TIMEOUT_S:g}s"}))
        try:
            # One thread per process: the notebooks run torch and a Jupyter kernel, not GIL-free numpy.
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        except BaseException:
            own.close()
            raise
        own.callback(cluster.close)
    address = scheduler or cluster.scheduler_address
    try:
        client = _connect(scheduler or cluster, connect_timeout, address)
    except BaseException:
        own.close()
        raise
    finished = False
    bar = tqdm(total=len(jobs), desc="notebooks", unit="job", disable=not progress)
    try:
        (out / "notebooks").mkdir(parents=True, exist_ok=True)
        _clean_partials(out)
        # Jobs are submitted only as worker threads become free: the scheduler would send every job to a
        # worker at once (a group of one task each is never queued), and a worker's death counts against all
        # the jobs sent to it, so one job that kills its worker would fail the others waiting there.
        queue = list(jobs)
        futures: dict = {}
        pending: set = set()
        no_workers_since: float | None = None
        warned = False
        while queue or pending:
            slots = sum(client.nthreads().values())
            while queue and len(pending) < slots:
                job = queue.pop(0)
                fut = client.submit(execute_job, job, out, cwd, force, threads,
                                    key=f"nb-{job.name}-{job.key[:12]}", pure=False)
                futures[fut] = job
                pending.add(fut)
            ready: set = set()
            if pending:
                try:
                    ready, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    pass
            else:
                time.sleep(POLL_S)
            for fut in ready:
                try:
                    res = fut.result()
                except Exception as exc:  # KilledWorker, a lost scheduler: the job's result, not the batch's end
                    res = _lost_job(futures[fut], out, exc)
                done(res)
            if cluster is not None and len(cluster.workers) < len(cluster.worker_spec):
                # A nanny closed for good (see LOST_WORKER_TIMEOUT_S): our own cluster must not run dry.
                cluster.scale(int(workers))
            if ready or not (queue or pending):
                continue
            if slots:
                no_workers_since, warned = None, False
                continue
            now = time.monotonic()
            no_workers_since = no_workers_since or now
            idle = now - no_workers_since
            if idle >= NO_WORKERS_WARN_S and not warned:
                warned = True
                bar.set_postfix_str("no workers")
                logger.warning("no Dask workers connected to %s; %d job(s) waiting. Start some "
                               "(`dask worker %s`) or press Ctrl-C (finished jobs are kept)%s", address,
                               len(pending) + len(queue), address,
                               f"; waiting jobs fail after {no_workers_timeout:g} s" if no_workers_timeout else "")
            if no_workers_timeout is not None and idle >= no_workers_timeout:
                if pending:
                    client.cancel(list(pending))
                for job in sorted([futures[f] for f in pending] + queue, key=lambda j: j.name):
                    done(JobResult(job.name, "failed", str(job.output(out)),
                                   error=f"no Dask workers connected to {address} for {no_workers_timeout:g} s; "
                                         "start workers and run the batch again"))
                pending, queue = set(), []
        finished = True
        return results
    finally:
        bar.close()
        try:
            client.close()
        finally:
            own.close()
        if finished or cluster is not None:  # nothing runs any more: what is left is stale
            _clean_partials(out)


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


def _archived_records(out: Path) -> dict[int, Path]:
    """N -> ``batch.N.json``: the records of earlier invocations into ``out``."""
    found = {p.stem.split(".", 1)[1]: p for p in out.glob("batch.*.json")}
    return {int(n): p for n, p in found.items() if n.isdigit()}


def batch_records(out: str | Path) -> list[Path]:
    """The invocation records in ``out``, oldest first: ``batch.1.json``, ``batch.2.json``, ..., ``batch.json``."""
    out = Path(out)
    older = [p for _, p in sorted(_archived_records(out).items())]
    return older + ([out / "batch.json"] if (out / "batch.json").is_file() else [])


def archive_batch_record(out: Path) -> Path | None:
    """Move ``out/batch.json`` (the previous invocation's record) to the next free ``batch.N.json``."""
    current = out / "batch.json"
    if not current.is_file():
        return None
    target = out / f"batch.{1 + max(_archived_records(out), default=0)}.json"
    os.replace(current, target)
    return target


def select_jobs(jobs: list[Job], only: Iterable[str] | None, path: str | Path = "the parameter file") -> list[Job]:
    """The jobs ``--only`` names (by job name or notebook name); every job when it names none."""
    if not only:
        return list(jobs)
    wanted = set(only)
    picked = [j for j in jobs if j.name in wanted or j.notebook.stem in wanted]
    if not picked:
        raise ConfigError(f"--only {sorted(wanted)} matches no job of {path}; jobs: {[j.name for j in jobs]}")
    return picked


def run_batch(params: str | Path, out: str | Path = "reports", *, scheduler: str | None = None,
              workers: int = 1, download: bool = False, data_dir: str | Path = "data", force: bool = False,
              progress: bool = True, only: Iterable[str] | None = None, cwd: str | Path | None = None,
              notebooks: str | Path | None = None, device: str | None = None,
              connect_timeout: float = CONNECT_TIMEOUT_S,
              no_workers_timeout: float | None = NO_WORKERS_TIMEOUT_S) -> list[JobResult]:
    """``advslam batch``: validate, (download), execute the jobs, collect the scraps; returns the results.
    Notebooks run in ``cwd`` (default: the current directory), which relative parameters refer to. The
    results of the jobs that finished are written however the batch ends. ``device``: every notebook's
    gradient device (its ``device`` parameter), over the file's."""
    check_options(out, workers)
    cfg = load_config(params, out, notebooks, {"device": device} if device else None)
    jobs = select_jobs(cfg.jobs, only, cfg.path)
    if download and cfg.download:
        download_sequences(cfg.download, data_dir)
    results: list[JobResult] = []
    started, t0 = time.strftime("%Y-%m-%dT%H:%M:%S%z"), time.perf_counter()
    out_dir = Path(out)
    archived = False

    def record(interrupted: bool) -> None:
        # This invocation's own record (results.json keeps the scraps of every job this code finished, also in
        # earlier invocations; a notebook of other code is not collected): its wall time, where it ran and which
        # jobs it executed rather than found done. The record of an earlier invocation into the same directory
        # is kept as batch.N.json, so a resumed batch still says which invocation ran each job and how long it
        # took. It is rewritten as each job ends, so a batch killed outright (its machine shut down) still
        # leaves the record of the jobs it finished, marked interrupted.
        nonlocal archived
        if not archived:
            archive_batch_record(out_dir)
            archived = True
        atomic_write_json(out_dir / "batch.json",
                          {"params_file": str(cfg.path), "params_sha256": sha256_file(cfg.path),
                           "started": started, "wall_seconds": round(time.perf_counter() - t0, 1),
                           "interrupted": interrupted, "jobs_planned": [j.name for j in jobs],
                           "workers": workers, "scheduler": scheduler, "machine": provenance()["machine"],
                           "git_sha": git_sha(),
                           "jobs": [asdict(r) for r in sorted(results, key=lambda r: r.name)]})

    def on_result(res: JobResult) -> None:
        results.append(res)
        record(interrupted=True)  # until the last job: the batch may yet be killed

    interrupted = True  # until run_jobs returns: Ctrl-C, a lost scheduler
    try:
        run_jobs(jobs, out, scheduler=scheduler, workers=workers, cwd=cwd, force=force, progress=progress,
                 on_result=on_result, connect_timeout=connect_timeout,
                 no_workers_timeout=no_workers_timeout)
        interrupted = False
    finally:
        if (out_dir / "notebooks").is_dir():  # something may have run
            collect_results(cfg.jobs, out)
            record(interrupted)
    return results
