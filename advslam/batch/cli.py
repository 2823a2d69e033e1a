"""``advslam batch``: notebooks x parameters on Dask."""

from __future__ import annotations

import argparse

# Constants only: advslam.batch.runner imports nothing heavy at module level.
from advslam.batch.runner import CONNECT_TIMEOUT_S, NO_WORKERS_TIMEOUT_S


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="execute every (notebook, parameters) job of a params/*.yaml with papermill "
                                     "as Dask tasks; finished jobs are skipped, so a rerun resumes")
    p.add_argument("params", help="parameter file, e.g. params/offline.yaml")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://HOST:8786); "
                                                     "default: a LocalCluster on this machine")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for --scheduler to answer (default {CONNECT_TIMEOUT_S:g})")
    p.add_argument("--no-workers-timeout", type=float, default=NO_WORKERS_TIMEOUT_S, metavar="S",
                   help="with no Dask worker connected for this long, the waiting jobs fail "
                        f"(default {NO_WORKERS_TIMEOUT_S:g}; 0 = wait forever)")
    p.add_argument("--workers", type=int, default=1,
                   help="LocalCluster worker processes (1 thread each); 0 = run serially in this process")
    p.add_argument("--out", default="reports", help="executed notebooks, figures, results.csv/json")
    p.add_argument("--notebooks", default=None, metavar="DIR",
                   help="the notebooks the jobs name (default: the file's 'notebooks:', else the package's own "
                        "notebooks/, wherever the parameter file is kept)")
    p.add_argument("--download", action="store_true", help="fetch the TUM sequences the file lists first")
    p.add_argument("--data-dir", default="data", help="where --download puts TUM sequences")
    p.add_argument("--only", nargs="+", default=None, help="run only these jobs (names or notebook names)")
    p.add_argument("--force", action="store_true", help="re-execute finished jobs too")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--device", default=None,
                   help="where every notebook computes its gradients (its device parameter): cpu, cuda[:N] or auto "
                        "(a CUDA GPU when there is one); default: the file's, else each notebook's own")
    p.add_argument("--dry-run", action="store_true",
                   help="run nothing: list each job's runs, frames and gradients and the wall time the cost model "
                        "predicts for --workers on this machine (measuring its unit costs once, cached)")
    p.add_argument("--calibrate", action="store_true", help="with --dry-run: measure the unit costs again")
    p.set_defaults(func=_batch)


def _batch(args: argparse.Namespace) -> int:
    from advslam.batch.runner import check_options, run_batch

    if args.dry_run:
        from advslam.batch.cost import dry_run

        check_options(args.out, args.workers)
        dry_run(args.params, args.out, workers=args.workers, data_dir=args.data_dir, notebooks=args.notebooks,
                only=args.only, recalibrate=args.calibrate, device=args.device)
        return 0

    results = run_batch(args.params, args.out, scheduler=args.scheduler, workers=args.workers,
                        download=args.download, data_dir=args.data_dir, force=args.force,
                        progress=not args.no_progress, only=args.only, connect_timeout=args.connect_timeout,
                        no_workers_timeout=args.no_workers_timeout or None,
                        notebooks=args.notebooks, device=args.device)
    failed = [r for r in results if r.status == "failed"]
    counts = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    retried = [r for r in results if r.retries]
    print(f"batch: {counts['done']} done, {counts['skipped']} skipped, {counts['failed']} failed"
          f"{f' ({len(retried)} retried after a worker died)' if retried else ''}; "
          f"results in {args.out}/results.csv")
    for r in retried:
        print(f"  RETRIED {r.name}: {r.retries} time(s), {r.status}")
    for r in failed:
        print(f"  FAILED {r.name}: see {r.output}\n    {(r.error or '').strip().splitlines()[-1:]}")
    return 1 if failed else 0
