"""Every notebook, executed with params/smoke.yaml by the batch runner; then its scraps, the report built
from them, and ``pytest --nbval-lax`` on the executed notebooks (so plain ``python -m pytest`` covers nbval)."""

from __future__ import annotations

import contextlib

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from advslam.batch.runner import load_config, run_batch
from advslam.report.build import write_report

sys.path.insert(0, str(Path(__file__).parent))
from goldens import assert_matches, record  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "params" / "smoke.yaml"
SANITIZE = ROOT / "tests" / "nbval_sanitize.cfg"


@contextlib.contextmanager
def _fresh_cache(path: Path):
    """The smoke batch on a cache of its own and on one thread per kernel. FGSM's sign of a near-zero gradient
    follows the order torch's threads sum in, and a few flipped pixels move the SLAM run (measured: the FGSM
    run's ATE is 0.00294 m on one thread, 0.00228 m on two), so the guard pins the thread count rather than
    inherit whatever earlier tests left in the environment; bank entries of other tests are not reused."""
    from advslam.batch.runner import THREAD_ENV

    with pytest.MonkeyPatch.context() as mp:
        for k, v in {"ADVSLAM_CACHE": str(path), **{k: "1" for k in THREAD_ENV}}.items():
            mp.setenv(k, v)
        yield


@pytest.fixture(scope="module")
def executed(tmp_path_factory, shared) -> dict:
    """Run the smoke batch once (serially, in-process papermill) and return results.json's jobs."""
    shared("models/imagenet/mobilenet_v2_1.0_224_quant.tflite")  # the default surrogate
    out = tmp_path_factory.mktemp("smoke")
    with _fresh_cache(tmp_path_factory.mktemp("smoke-cache")):
        results = run_batch(SMOKE, out, workers=0, progress=False, cwd=ROOT)
    failed = {r.name: r.error for r in results if r.status == "failed"}
    assert not failed, f"notebooks failed (executed copies in {out}/notebooks): {failed}"
    jobs = json.loads((out / "results.json").read_text())["jobs"]
    return {"out": out, "jobs": jobs}


def _numbers(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, list):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield value


def _by_method(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r["method"], []).append(r)
    return out


def test_every_notebook_ran_and_glued_finite_numbers(executed) -> None:
    jobs = executed["jobs"]
    assert sorted(jobs) == sorted(j.name for j in load_config(SMOKE).jobs)
    for name, entry in jobs.items():
        assert entry["scraps"], f"{name} glued nothing"
        nums = list(_numbers(entry["scraps"]))
        assert nums and all(math.isfinite(v) for v in nums), f"{name}: non-finite scraps"
        figs = list(Path(entry["parameters"]["figures_dir"]).glob("*.png"))
        assert figs, f"{name} saved no figure"


def test_executed_notebooks_embed_every_figure_they_save(executed) -> None:
    import nbformat

    for name, entry in executed["jobs"].items():
        saved = list(Path(entry["parameters"]["figures_dir"]).glob("*.png"))
        nb = nbformat.read(entry["executed"], as_version=4)
        shown = sum("image/png" in out.get("data", {}) for cell in nb.cells if cell.cell_type == "code"
                    for out in cell.get("outputs", []))
        assert shown >= len(saved), f"{name}: {len(saved)} figures saved, {shown} embedded in {entry['executed']}"


def test_quickstart_baseline_attack_and_control(executed) -> None:
    s = executed["jobs"]["00_quickstart"]["scraps"]
    assert s["sequence"] == "synthetic"
    assert s["baseline_ate_m"] < 0.02  # the clean run on the synthetic sequence tracks well
    assert s["baseline_untracked_pct"] == 0
    rows = _by_method(s["quickstart"])
    assert set(rows) == {"none", "fgsm", "noise"}
    assert rows["fgsm"][0]["attacked_frac"] == 1.0 and rows["noise"][0]["attacked_frac"] == 1.0


def test_schedules_attack_the_frames_they_should(executed) -> None:
    jobs = executed["jobs"]
    rate = _by_method(jobs["03_rate"]["scraps"]["rate"])
    assert [r["rate"] for r in rate["fgsm"]] == ["1/2"]
    assert rate["fgsm"][0]["attacked_frac"] == pytest.approx(0.5)  # 24 frames, F = 1/2
    assert rate["noise"][0]["attacked_frac"] == pytest.approx(0.5)
    t = jobs["04_time_adaptive"]["scraps"]
    assert 0.0 <= t["fgsm_attacked_frac"] < 1.0  # frames 0 and 1 are never attacked
    det = jobs["05_spatial"]["scraps"]["detection_stats"]
    assert det["frames"] == 24 and det["detector"] == "oracle"
    assert 0 < det["frames_with_detection_pct"] <= 100 and 0 < det["mean_box_area_pct"] < 100
    spatial = _by_method(jobs["05_spatial"]["scraps"]["spatial"])
    assert spatial["fgsm"][0]["attacked_frac"] == pytest.approx(det["frames_with_detection_pct"] / 100)


def test_controls_stand_beside_every_attack(executed) -> None:
    jobs = executed["jobs"]
    for name, scrap in (("02_all_frames", "all_frames"), ("07_targeted", "targeted"), ("08_depth", "depth")):
        rows = _by_method(jobs[name]["scraps"][scrap])
        assert "none" in rows and "noise" in rows, name
    all_frames = jobs["02_all_frames"]["scraps"]["all_frames"]
    assert {r["surrogate"] for r in all_frames if r["method"] == "fgsm"} == {
        "tflite:mobilenet_v2_1.0_224_quant", "random:mobilenetv2_100"}
    transfer = jobs["09_transferability"]["scraps"]["transfer"]
    assert {r["surrogate"] for r in transfer} == {"tflite:mobilenet_v2_1.0_224_quant", "random:mobilenetv2_100",
                                                  "noise (control)"}
    kp = jobs["06_features"]["scraps"]
    assert kp["n_keypoints_clean"] > 0 and 0 <= kp["repeatability_fgsm"] <= 1
    stats = {r["method"]: r for r in jobs["01_perturbations"]["scraps"]["perturbation_stats"] if r["eps"] == 0.05}
    assert stats["fgsm"]["linf"] <= 0.05 + 1e-6 and stats["noise"]["linf"] <= 0.05 + 1e-6


def test_report_tables_have_the_study_rows(executed) -> None:
    out = executed["out"]
    tables = write_report(out / "results.json", out)
    t1 = tables["table1_ate"]
    rows = ["synthetic · orbslam2", "synthetic · full"]  # the study's system class first, a row per profile
    assert list(t1.index) == rows and list(t1.columns) == ["baseline", "eps=0.1"]
    assert list(tables["table2_untracked"].index) == rows
    assert list(tables["table1_noise_control"].columns) == ["noise eps=0.1"]
    assert list(tables["table3_detections"].index) == ["synthetic"]
    tr = tables["transfer_ate_increase"]
    assert list(tr.columns) == ["orb"] and "noise (control)" in tr.index
    readme = (out / "README.md").read_text()
    assert "Table 1" in readme and "git:" in readme and (out / "tables" / "table1_ate.csv").is_file()


def test_nbval_on_executed_notebooks(executed) -> None:
    nbs = sorted(str(p) for p in (executed["out"] / "notebooks").glob("[0-9]*.ipynb")
                 if not p.name.endswith(".failed.ipynb"))
    assert len(nbs) == len(executed["jobs"])
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--nbval-lax",
                           "--nbval-current-env", "--sanitize-with", str(SANITIZE), *nbs],
                          cwd=ROOT, env=dict(os.environ), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def test_notebooks_read_as_sections_close_with_what_the_run_shows_then_provenance(executed) -> None:
    import nbformat

    for name, entry in executed["jobs"].items():
        nb = nbformat.read(entry["executed"], as_version=4)
        texts = [out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
                 for out in cell.get("outputs", []) if out.get("output_type") == "stream"]
        assert not any("Open3D" in t or "WebVisualizer" in t for t in texts), f"{name}: third-party chatter"
        intro = nb.cells[0].source
        assert nb.cells[0].cell_type == "markdown" and "**What is measured.**" in intro, name
        # provenance in one collapsed cell at the end; the body's tables without its columns
        prov = nb.cells[-1]
        assert "provenance" in prov.metadata.get("tags", []), f"{name}: no provenance cell at the end"
        assert prov.metadata.get("jupyter", {}).get("source_hidden"), f"{name}: provenance cell not collapsed"
        assert "code_version" in "".join(o.get("data", {}).get("text/html", "") for o in prov.get("outputs", []))
        body = "".join(o.get("data", {}).get("text/html", "") for cell in nb.cells[:-1] if cell.cell_type == "code"
                       for o in cell.get("outputs", []))
        assert "code_version" not in body and "git_sha" not in body, f"{name}: provenance columns in the body"
        last = nb.cells[-2]
        shown = "".join(o.get("data", {}).get("text/markdown", "") for o in last.get("outputs", []))
        assert shown.startswith("**What this run shows.**"), f"{name}: no closing statement"
        conclusion = entry["scraps"]["conclusion"]
        assert conclusion and all(line in shown for line in conclusion), name


def test_every_notebook_glues_the_provenance_report_check_reads(executed) -> None:
    from advslam.report.build import load_results
    from advslam.report.check import check_provenance

    check = check_provenance(load_results(executed["out"] / "results.json"))
    # One code version behind every job and run; a dirty tree (tests run on uncommitted code) is the only
    # problem allowed here.
    assert len(check.code_versions) == 1, check.problems
    assert all(p.startswith("dirty tree") for p in check.problems), check.problems
    assert check.n_runs > 0


def test_the_dry_run_plans_the_runs_and_gradients_the_smoke_batch_made(executed) -> None:
    """``advslam batch --dry-run`` counts what runs without running it: per job the distinct runs its notebook
    used (exactly; at most the plan where the notebook decides as it goes) and the gradients its new runs took."""
    from advslam.batch.plan import gradient_count, plan_job
    from advslam.report.check import PROVENANCE_SCRAP

    adaptive = {"04_time_adaptive", "05_spatial", "10_breakpoints"}  # the plan is an upper bound there
    seen: set[str] = set()
    planned_before: list = []
    for job in load_config(SMOKE, executed["out"]).jobs:
        p = plan_job(job.name, job.notebook, job.parameters)
        ran = list(dict.fromkeys(r["out_dir"] for r in executed["jobs"][job.name]["scraps"][PROVENANCE_SCRAP]["runs"]))
        new = [d for d in ran if d not in seen]
        seen |= set(ran)
        took = sum(json.loads((Path(d) / "run.json").read_text())["summary"]["gradients"] for d in new)
        planned = gradient_count(planned_before + p.runs) - gradient_count(planned_before)
        planned_before += p.runs
        if job.name in adaptive:
            assert len(ran) <= len(set(p.runs)) and took <= planned, job.name
        else:
            assert (len(ran), took) == (len(set(p.runs)), planned), job.name


def test_report_states_findings_for_the_smoke_grid(executed) -> None:
    out = executed["out"]
    write_report(out / "results.json", out)
    readme = (out / "README.md").read_text()
    assert "## Findings" in readme and "## Paper vs this project" in readme and "## Limitations" in readme
    assert "(`02_all_frames`)" in readme and "against noise" in readme


# ---- regression guard: the committed quickstart numbers -------------------------------------------------------

#: The smoke batch's 00_quickstart scraps (24 synthetic frames, ORB, FGSM from the TFLite MobileNetV2 and one
#: noise seed), as committed, one entry per numerics fingerprint (:mod:`goldens`). Regenerate with
#: ``python tests/test_notebooks.py --write`` (one notebook, ~1 min; it records this machine's entry) and commit
#: the file with the reason; after an intended change of results, drop the other machines' entries.
QUICKSTART = ROOT / "tests" / "data" / "quickstart_smoke_scraps.json"
#: Provenance and prose: they name the code, not the numbers.
NOT_NUMBERS = ("provenance", "conclusion", "code_version", "git_sha")


def _comparable(scraps: dict) -> dict:
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in NOT_NUMBERS}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    return strip({k: v for k, v in scraps.items() if k not in NOT_NUMBERS})


#: Tolerance of the comparison (metres for ATEs; the same absolute bound on every number). On one pinned thread
#: count (see _fresh_cache) reruns agree to ~1e-7 m; 1e-6 m is far below any effect the study measures (mm):
#: anything larger is a change of behaviour.
ABS_TOL = 1e-6


def _close(got, want) -> bool:
    if isinstance(want, dict):
        return isinstance(got, dict) and got.keys() == want.keys() and all(_close(got[k], want[k]) for k in want)
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(map(_close, got, want))
    if isinstance(want, float) and isinstance(got, (int, float)):
        return got == pytest.approx(want, abs=ABS_TOL, nan_ok=True)
    return got == want


def test_quickstart_scraps_equal_the_committed_ones(executed) -> None:
    expected = json.loads(QUICKSTART.read_text())
    got = _comparable(executed["jobs"]["00_quickstart"]["scraps"])
    assert_matches(expected, "scraps", got, lambda mine: _close(got, mine["scraps"]),
                   f"00_quickstart's numbers (to {ABS_TOL} on this machine)",
                   "`python tests/test_notebooks.py --write`")


def _write_quickstart(out: Path) -> None:
    with _fresh_cache(out / "cache"):
        results = run_batch(SMOKE, out, workers=0, progress=False, cwd=ROOT, only=["00_quickstart"])
    assert all(r.status != "failed" for r in results), results
    scraps = json.loads((out / "results.json").read_text())["jobs"]["00_quickstart"]["scraps"]
    # Which commit made it: `git log tests/data/quickstart_smoke_scraps.json`.
    golden = json.loads(QUICKSTART.read_text()) if QUICKSTART.is_file() else {}
    golden = record({**golden, "by": "python tests/test_notebooks.py --write", "params": "params/smoke.yaml"},
                    {"scraps": _comparable(scraps)})
    QUICKSTART.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {QUICKSTART}")


if __name__ == "__main__":
    import tempfile

    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_notebooks.py --write  (re-executes the smoke quickstart, rewrites "
                 f"{QUICKSTART.relative_to(ROOT)})")
    with tempfile.TemporaryDirectory() as tmp:
        _write_quickstart(Path(tmp))


@pytest.mark.parametrize("notebook", sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb")))
def test_papermill_sees_every_parameter_the_cell_declares(notebook) -> None:
    """papermill's parser drops a line it cannot read (an '=' in the help comment is enough) and the batch then
    refuses that parameter: every assignment of the parameters cell must come back, typed, with its help."""
    import nbformat
    import papermill

    nb = nbformat.read(str(ROOT / "notebooks" / notebook), as_version=4)
    (cell,) = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    declared = [line.split(":")[0].split("=")[0].strip() for line in cell.source.splitlines()
                if line.strip() and not line.startswith((" ", "#"))]
    seen = papermill.inspect_notebook(str(ROOT / "notebooks" / notebook))
    assert list(seen) == declared
    assert all(p["inferred_type_name"] != "None" and p["help"] for p in seen.values())
