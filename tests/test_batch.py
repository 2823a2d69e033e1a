"""The batch runner on a tiny fake notebook: skipping, resuming after a crash, atomic outputs, scraps."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import nbformat
import pandas as pd
import pytest
import yaml

from advslam.batch import runner as batch
from advslam.batch.runner import collect_results, finished_key, load_config, run_batch
from advslam.errors import ConfigError

FAKE_PARAMETERS = 'value = 1\ncrash_if = ""\nkill_worker_if = ""\nfigures_dir = "figs"\n'
FAKE_BODY = """\
import os
import signal
from pathlib import Path
import scrapbook as sb
if kill_worker_if and os.path.exists(kill_worker_if):
    # fault injection: the kernel kills the Dask worker process that started it (as the OOM killer would)
    if Path(kill_worker_if).read_text() == "once":
        os.unlink(kill_worker_if)
    os.kill(os.getppid(), signal.SIGKILL)
    os._exit(1)
if crash_if and os.path.exists(crash_if):
    raise RuntimeError("simulated crash")
Path(figures_dir).mkdir(parents=True, exist_ok=True)
# what the executing batch has written so far under the final notebook names
finals = sorted(p.name for p in Path(figures_dir).parents[1].joinpath("notebooks").glob("*.ipynb")
                if not p.name.startswith("."))
sb.glue("double", value * 2)
sb.glue("rows", [{"value": value, "square": value * value}])
sb.glue("finals_seen", finals)
sb.glue("omp_threads", os.environ.get("OMP_NUM_THREADS", ""))
"""


def _fake_notebooks(root: Path) -> Path:
    nb_dir = root / "nbs"
    nb_dir.mkdir()
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    cell = nbformat.v4.new_code_cell(FAKE_PARAMETERS)
    cell.metadata["tags"] = ["parameters"]
    nb.cells = [cell, nbformat.v4.new_code_cell(FAKE_BODY)]
    nbformat.write(nb, str(nb_dir / "fake.ipynb"))
    return nb_dir


def _params(root: Path, doc: dict) -> Path:
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture()
def nb_dir(tmp_path: Path) -> Path:
    return _fake_notebooks(tmp_path)


def test_config_errors_name_the_problem(tmp_path: Path, nb_dir: Path) -> None:
    def bad(doc: dict, match: str) -> None:
        with pytest.raises(ConfigError, match=match):
            load_config(_params(tmp_path, {"notebooks": str(nb_dir), **doc}), tmp_path / "out")

    bad({"jobs": [{"notebook": "nope"}]}, r"unknown notebook 'nope'.*fake")
    bad({"jobs": [{"notebook": "fake", "parameters": {"valu": 2}}]}, r"no parameter\(s\) \['valu'\]")
    bad({"jobs": [{"notebook": "fake", "params": {}}]}, r"unknown key\(s\) \['params'\]")
    bad({"jobs": []}, "non-empty list")
    bad({"defaults": {"frmes": 3}, "jobs": [{"notebook": "fake"}]}, r"default\(s\) \['frmes'\]")
    bad({"job": [{"notebook": "fake"}]}, r"unknown top-level key\(s\) \['job'\]")
    bad({"jobs": [{"notebook": "fake", "name": "a"}, {"notebook": "fake", "name": "a"}]}, "used twice")
    (tmp_path / "broken.yaml").write_text("jobs: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(tmp_path / "broken.yaml")
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_defaults_names_and_automatic_parameters(tmp_path: Path, nb_dir: Path) -> None:
    cfg = load_config(_params(tmp_path, {"notebooks": str(nb_dir), "defaults": {"value": 5},
                                         "jobs": [{"notebook": "fake"}, {"notebook": "fake.ipynb",
                                                                        "parameters": {"value": 6}}]}),
                      tmp_path / "out")
    assert [j.name for j in cfg.jobs] == ["fake", "fake_2"]
    assert [j.parameters["value"] for j in cfg.jobs] == [5, 6]
    assert cfg.jobs[0].parameters["figures_dir"] == str(tmp_path / "out" / "figures" / "fake")
    assert cfg.jobs[0].key != cfg.jobs[1].key


def test_batch_skips_resumes_and_collects(tmp_path: Path, nb_dir: Path) -> None:
    out = tmp_path / "out"
    flag = tmp_path / "crash.flag"
    flag.write_text("")
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [
        {"notebook": "fake", "name": "ok", "parameters": {"value": 3}},
        {"notebook": "fake", "name": "crashy", "parameters": {"value": 4, "crash_if": str(flag)}}]})

    # First batch, on a one-worker Dask LocalCluster: one job crashes, the other finishes.
    res = {r.name: r for r in run_batch(params, out, workers=1, progress=False)}
    assert res["ok"].status == "done" and res["crashy"].status == "failed"
    assert "simulated crash" in res["crashy"].error
    nbs = out / "notebooks"
    assert sorted(p.name for p in nbs.iterdir()) == ["crashy.failed.ipynb", "ok.ipynb"]  # no partial file
    assert finished_key(nbs / "crashy.failed.ipynb") is None  # a failed notebook never counts as done
    results = json.loads((out / "results.json").read_text())["jobs"]
    assert list(results) == ["ok"]
    assert results["ok"]["scraps"]["double"] == 6
    assert results["ok"]["scraps"]["rows"] == [{"value": 3, "square": 9}]
    # The kernel's thread pools are sized to the job's share of the machine (all of it for one worker).
    assert results["ok"]["scraps"]["omp_threads"] == str(len(os.sched_getaffinity(0)))
    # While "ok" ran, its own executed notebook did not exist yet under the final name.
    assert "ok.ipynb" not in results["ok"]["scraps"]["finals_seen"]
    first_mtime = (nbs / "ok.ipynb").stat().st_mtime_ns

    # Rerun after the cause of the crash is gone: the finished job is skipped, the failed one resumes.
    flag.unlink()
    res = {r.name: r.status for r in run_batch(params, out, workers=0, progress=False)}
    assert res == {"ok": "skipped", "crashy": "done"}
    assert (nbs / "ok.ipynb").stat().st_mtime_ns == first_mtime
    assert not (nbs / "crashy.failed.ipynb").exists()
    table = pd.read_csv(out / "results.csv")
    assert set(table["job"]) == {"ok", "crashy"}
    doubles = table[table["scrap"] == "double"].set_index("job")["value"].astype(int).to_dict()
    assert doubles == {"ok": 6, "crashy": 8}
    # Each invocation's record is kept: the first one's says it ran "ok", the resumed one's that it ran "crashy".
    from advslam.batch.runner import batch_records

    records = [{j["name"]: j["status"] for j in json.loads(p.read_text())["jobs"]} for p in batch_records(out)]
    assert records == [{"ok": "done", "crashy": "failed"}, {"ok": "skipped", "crashy": "done"}]

    # Changed parameters invalidate only that job's notebook.
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [
        {"notebook": "fake", "name": "ok", "parameters": {"value": 7}},
        {"notebook": "fake", "name": "crashy", "parameters": {"value": 4, "crash_if": str(flag)}}]})
    res = {r.name: r.status for r in run_batch(params, out, workers=0, progress=False)}
    assert res == {"ok": "done", "crashy": "skipped"}


def test_the_record_is_written_as_jobs_finish(tmp_path: Path, nb_dir: Path, monkeypatch) -> None:
    """A batch killed outright (no finally runs) must still leave the record of the jobs it finished."""
    out = tmp_path / "out"
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [
        {"notebook": "fake", "name": "first", "parameters": {"value": 1}},
        {"notebook": "fake", "name": "second", "parameters": {"value": 2}}]})
    real, seen = batch.execute_job, {}

    def execute_job(job, *args, **kwargs):
        if job.name == "second":  # what a kill at this moment would leave on disk
            seen["record"] = json.loads((out / "batch.json").read_text())
            seen["archived"] = sorted(p.name for p in out.glob("batch.*.json"))
        return real(job, *args, **kwargs)

    monkeypatch.setattr(batch, "execute_job", execute_job)
    run_batch(params, out, workers=0, progress=False)
    assert seen["record"]["interrupted"] is True
    assert {j["name"]: j["status"] for j in seen["record"]["jobs"]} == {"first": "done"}
    assert seen["archived"] == []  # nothing earlier to keep
    final = json.loads((out / "batch.json").read_text())
    assert final["interrupted"] is False
    assert {j["name"]: j["status"] for j in final["jobs"]} == {"first": "done", "second": "done"}
    # A second invocation keeps the first one's final record once, however often it rewrites its own.
    run_batch(params, out, workers=0, progress=False)
    from advslam.batch.runner import batch_records

    records = [{j["name"]: j["status"] for j in json.loads(p.read_text())["jobs"]} for p in batch_records(out)]
    assert records == [{"first": "done", "second": "done"}, {"first": "skipped", "second": "skipped"}]


def test_changed_code_reexecutes_finished_jobs(tmp_path: Path, nb_dir: Path, monkeypatch) -> None:
    """A notebook executed by other code is not 'finished' for this code: its numbers may differ."""
    import advslam.batch.params

    out = tmp_path / "out"
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [{"notebook": "fake", "parameters": {"value": 2}}]})
    assert [r.status for r in run_batch(params, out, workers=0, progress=False)] == ["done"]
    assert [r.status for r in run_batch(params, out, workers=0, progress=False)] == ["skipped"]
    monkeypatch.setattr(advslam.batch.params, "package_version", lambda: "another-version")
    assert [r.status for r in run_batch(params, out, workers=0, progress=False)] == ["done"]
    assert [r.status for r in run_batch(params, out, workers=0, progress=False)] == ["skipped"]


def test_half_written_notebooks_are_ignored(tmp_path: Path, nb_dir: Path) -> None:
    out = tmp_path / "out"
    cfg = load_config(_params(tmp_path, {"notebooks": str(nb_dir), "jobs": [{"notebook": "fake"}]}), out)
    final = cfg.jobs[0].output(out)
    final.parent.mkdir(parents=True)
    final.write_text('{"cells": [')  # e.g. a copy cut short: not valid JSON, so not finished
    partial = final.with_name(".fake.123.partial.ipynb")
    partial.write_text("{}")
    assert finished_key(final) is None
    assert collect_results(cfg.jobs, out) == {}
    (res,) = run_batch(cfg.path, out, workers=0, progress=False)
    assert res.status == "done" and finished_key(final) == cfg.jobs[0].key
    assert not partial.exists()  # a killed batch's leftovers are cleaned up


def test_report_pivots_scraps_into_the_study_tables(tmp_path: Path) -> None:
    from advslam.report.build import write_report

    def row(seq, method, eps, ate, untracked, seed=0):
        return {"sequence": seq, "method": method, "eps": eps, "seed": seed, "ate_mean_origin_m": ate,
                "untracked_pct": untracked}

    jobs = {}
    for seq, k in (("fr1_desk", 1.0), ("fr1_360", 2.0)):
        rows = [row(seq, "none", 0.0, 0.01 * k, 0.0), row(seq, "fgsm", 0.05, 0.1 * k, 5.0),
                row(seq, "fgsm", 0.15, 0.3 * k, 20.0)]
        rows += [row(seq, "noise", 0.05, 0.01 * k + 0.001 * s, 0.0, seed=s) for s in range(3)]
        jobs[f"02_{seq}"] = {"notebook": "02_all_frames", "parameters": {"sequence": "synthetic"},
                             "scraps": {"all_frames": rows}}
    jobs["05"] = {"notebook": "05_spatial", "parameters": {}, "scraps": {"detection_stats": {
        "sequence": "fr1_desk", "detector": "darknet", "frames": 10, "frames_with_detection_pct": 40.0,
        "mean_box_area_pct": 12.5, "mean_box_area_pct_detected": 31.25, "mean_detections": 0.6}}}
    jobs["09"] = {"notebook": "09_transferability", "parameters": {}, "scraps": {"transfer": [
        {"surrogate": s, "features": f, "ate_increase_m": v}
        for s, f, v in (("tflite:m", "xfeat", 0.2), ("tflite:m", "orb", 0.1), ("noise (control)", "xfeat", 0.0))]}}
    (tmp_path / "results.json").write_text(json.dumps({"jobs": jobs}))
    tables = write_report(tmp_path / "results.json", tmp_path)
    t1 = tables["table1_ate"]
    assert list(t1.index) == ["fr1_360", "fr1_desk"]  # the study's order
    assert list(t1.columns) == ["baseline", "eps=0.05", "eps=0.15"]
    assert t1.loc["fr1_desk", "eps=0.15"] == pytest.approx(0.3) and t1.loc["fr1_360", "baseline"] == 0.02
    assert tables["table2_untracked"].loc["fr1_360", "eps=0.15"] == 20.0
    assert tables["table1_noise_control"].loc["fr1_desk", "noise eps=0.05"].endswith("(n=3)")
    assert tables["table3_detections"].loc["fr1_desk", "frames_with_detection_pct"] == 40.0
    tr = tables["transfer_ate_increase"]
    assert tr.loc["tflite:m", "orb"] == 0.1 and math.isnan(tr.loc["noise (control)", "orb"])
    md = (tmp_path / "tables" / "table1_ate.md").read_text().splitlines()
    assert md[0] == "| sequence | baseline | eps=0.05 | eps=0.15 |" and len(md) == 4
    readme = (tmp_path / "README.md").read_text()
    assert "## Provenance" in readme and "git:" in readme


# --- faults: dying workers, no workers, no scheduler, bad options --------------------------------------------

def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_a_local_cluster_whose_nanny_gave_up_gets_its_worker_back(tmp_path: Path, nb_dir: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The LocalCluster closes a nanny whose worker is not back within lost-worker-timeout (the batch sets
    it long: see LOST_WORKER_TIMEOUT_S); at 0 s it closes it at the first death, every time."""
    monkeypatch.setattr(batch, "LOST_WORKER_TIMEOUT_S", 0.0)
    once = tmp_path / "once.flag"
    once.write_text("once")
    out = tmp_path / "out"
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [
        {"notebook": "fake", "name": "flaky", "parameters": {"value": 5, "kill_worker_if": str(once)}}]})
    from dask.distributed import LocalCluster

    scaled, scale = [], LocalCluster.scale

    def recording_scale(self, n=0, *args, **kwargs):
        scaled.append(n)
        return scale(self, n, *args, **kwargs)

    monkeypatch.setattr(LocalCluster, "scale", recording_scale)
    res = run_batch(params, out, workers=1, progress=False, no_workers_timeout=120)
    assert [(r.name, r.status, r.retries) for r in res] == [("flaky", "done", 1)]
    assert 1 in scaled  # the batch started the closed nanny's worker again (closing scales to 0)


def test_killed_workers_fail_their_job_and_the_batch_goes_on(tmp_path: Path, nb_dir: Path) -> None:
    import dask
    import distributed  # noqa: F401 - loads its config defaults, which dask.config.set would otherwise drop on exit

    always, once = tmp_path / "always.flag", tmp_path / "once.flag"
    always.write_text("always")
    once.write_text("once")
    out = tmp_path / "out"
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [
        {"notebook": "fake", "name": "dies", "parameters": {"value": 4, "kill_worker_if": str(always)}},
        {"notebook": "fake", "name": "flaky", "parameters": {"value": 5, "kill_worker_if": str(once)}}]})
    # One retry (Dask's default is 3) keeps the test short; the local cluster's nanny restarts a dead worker.
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        res = {r.name: r for r in run_batch(params, out, workers=1, progress=False)}
    assert res["dies"].status == "failed" and res["dies"].retries == 1
    assert len(res["dies"].error.splitlines()) == 1 and "worker" in res["dies"].error
    assert res["flaky"].status == "done" and res["flaky"].retries == 1
    # The finished jobs' results are written, the killed job is recorded, nothing temporary stays behind.
    assert list(json.loads((out / "results.json").read_text())["jobs"]) == ["flaky"]
    batch = json.loads((out / "batch.json").read_text())
    recorded = {j["name"]: j for j in batch["jobs"]}
    assert recorded["dies"]["status"] == "failed" and recorded["flaky"]["retries"] == 1
    # The invocation's own record, for the report: its wall time covers its jobs, and where it ran.
    assert batch["wall_seconds"] >= max(j["seconds"] for j in batch["jobs"]) and batch["workers"] == 1
    assert batch["machine"] and batch["git_sha"] and batch["started"]
    assert batch["interrupted"] is False and batch["jobs_planned"] == ["dies", "flaky"]
    assert not [p.name for p in (out / "notebooks").iterdir() if p.name.startswith(".")]


def test_a_second_invocation_keeps_the_first_ones_record(tmp_path: Path) -> None:
    from advslam.batch.runner import archive_batch_record, batch_records

    (tmp_path / "batch.json").write_text('{"jobs": [], "n": 1}')
    assert archive_batch_record(tmp_path) == tmp_path / "batch.1.json"
    (tmp_path / "batch.json").write_text('{"jobs": [], "n": 2}')
    assert archive_batch_record(tmp_path) == tmp_path / "batch.2.json"
    (tmp_path / "batch.json").write_text('{"jobs": [], "n": 3}')
    assert [json.loads(p.read_text())["n"] for p in batch_records(tmp_path)] == [1, 2, 3]
    assert archive_batch_record(tmp_path / "nothing-here") is None


def test_no_workers_warns_then_gives_up(tmp_path: Path, nb_dir: Path, monkeypatch, caplog) -> None:
    import logging

    from dask.distributed import LocalCluster

    monkeypatch.setattr(batch, "NO_WORKERS_WARN_S", 0.0)
    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [{"notebook": "fake"}]})
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        with caplog.at_level(logging.WARNING, logger="advslam.batch.runner"):
            (res,) = run_batch(params, tmp_path / "out", scheduler=cluster.scheduler_address,
                               no_workers_timeout=1.0, progress=False)
    assert res.status == "failed" and "no Dask workers" in res.error
    assert "no Dask workers" in caplog.text and "dask worker" in caplog.text
    assert json.loads((tmp_path / "out" / "batch.json").read_text())["jobs"][0]["status"] == "failed"


def test_unreachable_scheduler_fails_fast_in_one_line(tmp_path: Path, nb_dir: Path, capsys) -> None:
    from advslam.cli import main

    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [{"notebook": "fake"}]})
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(ConfigError, match=f"cannot reach the Dask scheduler at {address}"):
        run_batch(params, tmp_path / "out", scheduler=address, connect_timeout=0.5, progress=False)
    argv = ["batch", str(params), "--out", str(tmp_path / "out"), "--scheduler", address, "--connect-timeout", "0.5"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and address in err[0]
    assert not (tmp_path / "out").exists()  # nothing is created before the options are known to work


def test_bad_batch_options_are_rejected(tmp_path: Path, nb_dir: Path, capsys) -> None:
    from advslam.cli import main

    params = _params(tmp_path, {"notebooks": str(nb_dir), "jobs": [{"notebook": "fake"}]})
    with pytest.raises(ConfigError, match="--workers -1"):
        run_batch(params, tmp_path / "out", workers=-1, progress=False)
    assert main(["batch", str(params), "--out", str(tmp_path / "out"), "--workers", "-1"]) == 2
    assert "--workers -1" in capsys.readouterr().err
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["batch", str(params), "--out", str(blocker), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocker) in err[0] and "directory" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_parameter_file_outside_the_checkout_finds_the_packages_notebooks_and_checks_types(tmp_path: Path):
    from advslam.core.paths import NOTEBOOKS
    from advslam.errors import ConfigError

    params = tmp_path / "exp" / "my.yaml"
    params.parent.mkdir()
    params.write_text("jobs:\n  - notebook: 02_all_frames\n    parameters: {frames: 20, eps_list: [0.1, 1]}\n")
    cfg = load_config(params, tmp_path / "out")
    assert cfg.notebooks_dir == NOTEBOOKS and cfg.jobs[0].notebook == NOTEBOOKS / "02_all_frames.ipynb"
    params.write_text("jobs:\n  - notebook: 02_all_frames\n    parameters: {frames: ten}\n")
    with pytest.raises(ConfigError, match=r"my\.yaml: jobs\[0\] \(02_all_frames, parameters\): parameter frames = "
                                          r"'ten' is not Optional\[int\]"):
        load_config(params, tmp_path / "out")
    params.write_text("defaults: {eps_list: [0.1, x]}\njobs:\n  - notebook: 02_all_frames\n")
    with pytest.raises(ConfigError, match=r"\(02_all_frames, defaults\): parameter eps_list\[1\] = .* is not list"):
        load_config(params, tmp_path / "out")
    with pytest.raises(ConfigError, match="notebook directory .* does not exist"):
        load_config(params, tmp_path / "out", notebooks=tmp_path / "nowhere")
