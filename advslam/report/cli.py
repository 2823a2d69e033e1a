"""``advslam report``: the study's tables, figures and ``README.md`` from a batch's scraps, or ``--check`` of
their provenance."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the study's Tables 1-3 and the transfer table (CSV + Markdown), figures "
                                      "and README.md with provenance, from a batch's results.json")
    # --out has no default: it used to be reports/, so a bare run rewrote the committed report from whatever
    # results.json lay there. Naming it makes "regenerate the committed report" (--out reports) a choice.
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the batch's --out: tables/, figures/ and README.md are written there (required, so that "
                        "a bare run cannot overwrite the committed reports/; give --out reports to regenerate "
                        "them on purpose)")
    p.add_argument("--results", default=None, metavar="JSON", help="the batch's results (default: DIR/results.json)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 when the runs behind the report come from different code versions, "
                        "a dirty tree or lack provenance, naming which")
    p.add_argument("--at-head", action="store_true",
                   help="with --check: also exit 1 when the report's code version is not this checkout's "
                        "(advslam.core.runkey.code_version), naming the runs that differ")
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from advslam.report.build import load_results, write_report

    results_path = args.results or Path(args.out) / "results.json"
    if args.check:
        from advslam.report.check import check_at_head, check_provenance

        results = load_results(results_path)
        check = check_at_head(results) if args.at_head else check_provenance(results)
        for problem in check.problems:
            print(f"{results_path}: {problem}")
        print(check.summary())
        return 0 if check.ok else 1
    if args.at_head:
        raise SystemExit("advslam report: --at-head goes with --check (it checks; it writes nothing)")
    tables = write_report(results_path, args.out)
    for name, df in tables.items():
        print(f"{name}: {len(df)} rows")
    print(f"report: {args.out}/README.md")
    return 0
