"""``advslam report --check``: can the numbers of a report be trusted to come from one code version?

Each notebook glues a ``provenance`` scrap (:meth:`advslam.study.notebook.Study.glue_provenance`): the commit and
:func:`advslam.core.runkey.code_version` of the kernel that executed it, and of every SLAM run its tables read (a run
may come from the cache, made by an earlier kernel; its ``run.json`` records both). The run records of the
tables also carry ``code_version`` and ``git_sha``. The check fails, naming the job or run, when

- a job glued no provenance, or a run record lacks its code version (*lacks provenance*);
- the runs and kernels behind the report come from more than one code version (*different code versions*);
- a commit is ``-dirty`` or ``unknown``: the batch's own (``results.json``), a kernel's or a run's (*dirty tree*).

Runs made at different commits with the same code version are fine: the code version covers every source that
decides a result (:data:`advslam.core.runkey.RESULT_SOURCES`), which is what the run cache keys on too.

``--check --at-head`` (:func:`check_at_head`) also fails when that version is not the checkout's own
:func:`advslam.core.runkey.code_version`: the report then describes code that is no longer there, and the line
names the jobs and runs made by another version.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

#: The scrap every notebook glues with its provenance.
PROVENANCE_SCRAP = "provenance"


@dataclass
class CheckResult:
    """What the check found: ``problems`` (one line each; empty = passed), the code versions and commits."""

    problems: list[str] = field(default_factory=list)
    code_versions: dict[str, list[str]] = field(default_factory=dict)  #: version -> where it was seen
    commits: dict[str, list[str]] = field(default_factory=dict)  #: commit -> where it was seen
    n_runs: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """One line: passed with the code version and commit, or how many problems."""
        if not self.ok:
            return f"provenance check FAILED ({len(self.problems)} problem(s))"
        return (f"provenance check passed: {self.n_runs} runs, "
                f"code version {', '.join(self.code_versions) or '-'}, "
                f"commit(s) {', '.join(sorted(self.commits)) or '-'}")


def _where(places: list[str], limit: int = 3) -> str:
    shown = ", ".join(places[:limit])
    return shown + (f" and {len(places) - limit} more" if len(places) > limit else "")


def _is_clean(sha: object) -> bool:
    return isinstance(sha, str) and sha not in ("", "unknown") and not sha.endswith("-dirty")


def check_provenance(results: dict) -> CheckResult:
    """Check a loaded ``results.json`` (see :func:`advslam.report.build.load_results`); see the module docstring."""
    res = CheckResult()
    versions: dict[str, list[str]] = defaultdict(list)
    commits: dict[str, list[str]] = defaultdict(list)
    dirty: list[str] = []

    def commit(sha: object, where: str) -> None:
        commits[str(sha)].append(where)
        if not _is_clean(sha):
            dirty.append(f"{where} ({sha})")

    batch_sha = (results.get("provenance") or {}).get("git_sha")
    if batch_sha is None:
        res.problems.append("lacks provenance: results.json has no provenance.git_sha (rerun `advslam batch`)")
    else:
        commit(batch_sha, "the batch (results.json)")
    seen_runs: set[str] = set()
    for job, entry in sorted(results["jobs"].items()):
        scraps = entry["scraps"]
        prov = scraps.get(PROVENANCE_SCRAP)
        if not isinstance(prov, dict) or not prov.get("code_version"):
            res.problems.append(f"lacks provenance: job {job} ({entry['notebook']}) glued no '{PROVENANCE_SCRAP}' "
                                "scrap (a notebook older than this check? rerun `advslam batch --force`)")
            continue
        versions[prov["code_version"]].append(f"job {job}")
        commit(prov.get("git_sha"), f"job {job}")
        for run in prov.get("runs") or []:
            name = run.get("out_dir") or run.get("run") or "?"
            if name in seen_runs:
                continue
            seen_runs.add(name)
            if not run.get("code_version"):
                res.problems.append(f"lacks provenance: run {name} of job {job} has no code version in its "
                                    "run.json (made before code versions were recorded: rerun it)")
                continue
            versions[run["code_version"]].append(f"run {name}")
            commit(run.get("git_sha"), f"run {name}")
        for scrap, value in sorted(scraps.items()):  # the tables' run records name their code version too
            if not isinstance(value, list):
                continue
            for i, rec in enumerate(value):
                if isinstance(rec, dict) and "run" in rec and "method" in rec and not rec.get("code_version"):
                    res.problems.append(f"lacks provenance: job {job}, scrap {scrap}[{i}] (run {rec['run']!r}) "
                                        "has no code_version")
                    break
    res.n_runs = len(seen_runs)
    if len(versions) > 1:
        res.problems.append("different code versions: " + "; ".join(
            f"{v} ({_where(w)})" for v, w in sorted(versions.items(), key=lambda kv: -len(kv[1]))))
    if dirty:
        res.problems.append(f"dirty tree: {_where(dirty)} (commit, then rerun what was made from uncommitted code)")
    res.code_versions, res.commits = dict(versions), dict(commits)
    return res


def check_at_head(results: dict, head: str | None = None) -> CheckResult:
    """:func:`check_provenance`, plus a problem when any job or run comes from a code version other than
    ``head`` (default: this checkout's :func:`advslam.core.runkey.code_version`), naming them."""
    from advslam.core.runkey import code_version

    head = head or code_version()
    res = check_provenance(results)
    stale = {v: w for v, w in res.code_versions.items() if v != head}
    if stale:
        n = sum(len(w) for w in stale.values())
        res.problems.append(f"not at HEAD: the checkout's code version is {head}, but {n} job(s)/run(s) come from "
                            + "; ".join(f"{v} ({_where(w)})" for v, w in sorted(stale.items()))
                            + " (regenerate the report: `advslam batch params/offline.yaml`)")
    return res
