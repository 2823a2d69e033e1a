"""``advslam report``: a results file it cannot use gives one error line naming it; the output directory is
always named (a bare run cannot rewrite the committed reports/), and the results default to its results.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from advslam.cli import main
from advslam.errors import DataError
from advslam.report.build import load_results

GOOD_JOB = {"notebook": "02_all_frames", "parameters": {"sequence": "synthetic"}, "scraps": {"all_frames": [
    {"sequence": "synthetic", "method": "none", "eps": 0.0, "ate_mean_origin_m": 0.01, "untracked_pct": 0.0},
    {"sequence": "synthetic", "method": "fgsm", "eps": 0.1, "ate_mean_origin_m": 0.02, "untracked_pct": 5.0}]}}

BAD = {
    "bad JSON": ('{"jobs": {', "not valid JSON"),
    "a list": ("[1, 2]", "expected an object with a 'jobs' mapping"),
    "jobs a list": ('{"jobs": []}', "expected an object with a 'jobs' mapping"),
    "job a string": ('{"jobs": {"a": "x"}}', "jobs.a is a str"),
    "no scraps": (json.dumps({"jobs": {"a": {"notebook": "n", "parameters": {}}}}), "jobs.a.scraps"),
    "record lacks columns": (json.dumps({"jobs": {"a": {**GOOD_JOB, "scraps": {"all_frames": [{"method": "none"}]}}}}),
                             "all_frames[0] lacks sequence, eps"),
    "record not an object": (json.dumps({"jobs": {"a": {**GOOD_JOB, "scraps": {"transfer": [3]}}}}),
                             "transfer[0] lacks surrogate, features"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_unusable_results_raise_one_data_error_naming_the_file(tmp_path: Path, case: str) -> None:
    text, what = BAD[case]
    path = tmp_path / "results.json"
    path.write_text(text)
    with pytest.raises(DataError) as err:
        load_results(path)
    assert str(path) in str(err.value) and what in str(err.value)


def test_cli_prints_one_line_not_a_traceback(tmp_path: Path, capsys) -> None:
    (tmp_path / "results.json").write_text('{"jobs": {"a": {"notebook": 3}}}')
    assert main(["report", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("advslam report: error: ") and str(tmp_path) in err[0]
    assert not (tmp_path / "README.md").exists()


def test_out_is_required_and_results_default_to_its_results_json(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["report"])
    assert exit_.value.code == 2 and "--out" in capsys.readouterr().err
    (tmp_path / "results.json").write_text(json.dumps({"jobs": {"02": GOOD_JOB}}))
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert "eps=0.1" in (tmp_path / "tables" / "table1_ate.md").read_text()
    assert (tmp_path / "README.md").is_file()


def test_results_elsewhere_are_read_from_results(tmp_path: Path) -> None:
    src = tmp_path / "batch" / "results.json"
    src.parent.mkdir()
    src.write_text(json.dumps({"jobs": {"02": GOOD_JOB}}))
    assert main(["report", "--out", str(tmp_path / "rep"), "--results", str(src)]) == 0
    assert (tmp_path / "rep" / "README.md").is_file() and not (src.parent / "README.md").exists()


# ---- advslam report --check ---------------------------------------------------------------------------------

def _run_record(run: str, version: str, sha: str, method: str = "noise") -> dict:
    return {"sequence": "synthetic", "run": run, "method": method, "eps": 0.1, "ate_mean_origin_m": 0.01,
            "untracked_pct": 0.0, "code_version": version, "git_sha": sha}


def _provenanced(version_of: dict[str, str], sha: str = "a" * 40, kernel_sha: str | None = None) -> dict:
    """Results of two jobs whose runs (name -> code version) were made at commit ``sha``."""
    jobs = {}
    for job, runs in (("02_a", ["baseline", "noise s0"]), ("02_b", ["noise s1"])):
        recs = [_run_record(r, version_of[r], sha) for r in runs]
        prov = {"git_sha": kernel_sha or sha, "code_version": version_of[runs[0]],
                "runs": [{"run": r, "out_dir": f"runs/{r}", "code_version": version_of[r], "git_sha": sha}
                         for r in runs]}
        jobs[job] = {"notebook": "02_all_frames", "parameters": {}, "scraps": {"all_frames": recs,
                                                                               "provenance": prov}}
    return {"jobs": jobs, "provenance": {"git_sha": kernel_sha or sha}}


def _check(tmp_path: Path, results: dict, capsys) -> tuple[int, str]:
    (tmp_path / "results.json").write_text(json.dumps(results))
    code = main(["report", "--out", str(tmp_path), "--check"])
    assert not (tmp_path / "README.md").exists()  # --check writes nothing
    return code, capsys.readouterr().out


def test_check_passes_when_every_run_has_one_code_version_at_a_clean_commit(tmp_path: Path, capsys) -> None:
    versions = dict.fromkeys(["baseline", "noise s0", "noise s1"], "c0de")
    code, out = _check(tmp_path, _provenanced(versions), capsys)
    assert code == 0 and "passed" in out and "c0de" in out and "3 runs" in out


def test_check_names_the_runs_of_another_code_version(tmp_path: Path, capsys) -> None:
    versions = {"baseline": "c0de", "noise s0": "c0de", "noise s1": "0ld"}
    code, out = _check(tmp_path, _provenanced(versions), capsys)
    assert code == 1
    line = next(x for x in out.splitlines() if "different code versions" in x)
    assert "0ld (job 02_b, run runs/noise s1)" in line and "c0de" in line


def test_check_at_head_fails_when_the_report_is_not_the_checkouts_code(tmp_path: Path, capsys) -> None:
    from advslam.core.runkey import code_version

    (tmp_path / "results.json").write_text(json.dumps(_provenanced(dict.fromkeys(["baseline", "noise s0",
                                                                                  "noise s1"], "0ld"))))
    assert main(["report", "--out", str(tmp_path), "--check"]) == 0  # one version, clean: the plain check passes
    assert main(["report", "--out", str(tmp_path), "--check", "--at-head"]) == 1
    line = next(x for x in capsys.readouterr().out.splitlines() if "not at HEAD" in x)
    assert code_version() in line and "0ld (job 02_a, run runs/baseline, run runs/noise s0 and 2 more)" in line
    head = dict.fromkeys(["baseline", "noise s0", "noise s1"], code_version())
    (tmp_path / "results.json").write_text(json.dumps(_provenanced(head)))
    assert main(["report", "--out", str(tmp_path), "--check", "--at-head"]) == 0


def test_check_fails_on_a_dirty_tree_and_says_where(tmp_path: Path, capsys) -> None:
    versions = dict.fromkeys(["baseline", "noise s0", "noise s1"], "c0de")
    code, out = _check(tmp_path, _provenanced(versions, kernel_sha="b" * 40 + "-dirty"), capsys)
    assert code == 1 and "dirty tree" in out and "results.json" in out and "-dirty" in out


def test_check_fails_when_a_job_or_a_run_lacks_provenance(tmp_path: Path, capsys) -> None:
    versions = dict.fromkeys(["baseline", "noise s0", "noise s1"], "c0de")
    results = _provenanced(versions)
    del results["jobs"]["02_b"]["scraps"]["provenance"]
    results["jobs"]["02_a"]["scraps"]["all_frames"][1]["code_version"] = None
    code, out = _check(tmp_path, results, capsys)
    assert code == 1
    assert "job 02_b (02_all_frames) glued no 'provenance' scrap" in out
    assert "job 02_a, scrap all_frames[1] (run 'noise s0') has no code_version" in out


def test_readme_names_the_batch_commit_of_results_json(tmp_path: Path) -> None:
    versions = dict.fromkeys(["baseline", "noise s0", "noise s1"], "c0de")
    (tmp_path / "results.json").write_text(json.dumps(_provenanced(versions, sha="f" * 40)))
    assert main(["report", "--out", str(tmp_path)]) == 0
    readme = (tmp_path / "README.md").read_text()
    assert f"- git: `{'f' * 40}`" in readme and "provenance check passed" in readme


# ---- Findings, paper vs this project, limitations -----------------------------------------------------------

def _grid(attack_ate: float, noise_ates: list[float]) -> dict:
    rows = [{"sequence": "synthetic", "run": "baseline", "method": "none", "eps": 0.0, "seed": 0, "surrogate": "-",
             "ate_mean_origin_m": 0.001, "untracked_pct": 0.0, "attacked_frac": 0.0},
            {"sequence": "synthetic", "run": "fgsm", "method": "fgsm", "eps": 0.1, "seed": 0,
             "surrogate": "tflite:m", "ate_mean_origin_m": attack_ate, "untracked_pct": 0.0, "attacked_frac": 1.0}]
    rows += [{"sequence": "synthetic", "run": f"noise s{i}", "method": "noise", "eps": 0.1, "seed": i,
              "surrogate": "-", "ate_mean_origin_m": v, "untracked_pct": 0.0, "attacked_frac": 1.0}
             for i, v in enumerate(noise_ates)]
    return {"jobs": {"02": {"notebook": "02_all_frames", "parameters": {"sequence": "synthetic", "frames": 150},
                            "scraps": {"all_frames": rows}}}}


def test_one_attacked_run_is_beyond_noise_only_outside_the_controls_prediction_interval() -> None:
    from advslam.report import findings
    from advslam.report.stats import mean_ci, prediction_interval

    control = [0.010, 0.012, 0.011, 0.013]
    pi, ci = prediction_interval(control), mean_ci(control)
    assert pi.low < ci.low < ci.high < pi.high  # one run scatters more than the mean of four
    assert findings.verdict([pi.high * 1.01], control)[0] == findings.BEYOND
    assert findings.verdict([pi.low * 0.99], control)[0] == findings.BELOW
    # outside the CI of the control's mean but inside its run-to-run spread: scatter, not an effect
    assert findings.verdict([(ci.high + pi.high) / 2], control)[0] == findings.NONE
    said, cmp = findings.verdict([0.05], [0.01])
    assert said == findings.UNDECIDED and cmp.interval is None
    # every noise seed left 0 % untracked: no spread to judge one frame lost (or fifty) by
    said, cmp = findings.verdict([0.67], [0.0] * 5)
    assert said == findings.NO_SPREAD and cmp.interval is None and cmp.mde is None


def test_an_attack_over_seeds_is_beyond_noise_when_the_difference_of_means_excludes_zero() -> None:
    from advslam.report import findings

    control = [0.010, 0.012, 0.011, 0.013, 0.012]
    said, cmp = findings.verdict([0.020, 0.021, 0.022, 0.019, 0.020], control)
    assert said == findings.BEYOND and cmp.interval.low > 0 and cmp.interval.mean == pytest.approx(0.0088)
    assert findings.verdict([0.011, 0.013, 0.010, 0.012, 0.012], control)[0] == findings.NONE
    assert findings.verdict([0.001, 0.002, 0.001, 0.002, 0.001], control)[0] == findings.BELOW


def test_with_no_effect_about_one_verdict_in_twenty_says_beyond_or_below() -> None:
    """Both halves of the rule, simulated with no effect: one run against five control seeds (prediction
    interval) and three or five attacked seeds against five (Welch's CI of the difference)."""
    from advslam.report import findings

    rng = np.random.default_rng(1)
    for n_attack in (1, 3, 5):
        calls = sum(findings.verdict(list(rng.normal(1, 0.2, n_attack)), list(rng.normal(1, 0.2, 5)))[0]
                    != findings.NONE for _ in range(1000))
        assert 0.02 < calls / 1000 < 0.08, n_attack


def test_the_prediction_interval_covers_a_new_run_95_percent_of_the_time() -> None:
    from advslam.report.stats import prediction_interval

    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(2000):
        x = rng.normal(1.0, 0.2, 6)
        pi = prediction_interval(x[:5])
        hits += pi.low <= x[5] <= pi.high
    assert 0.93 < hits / 2000 < 0.97


def test_a_finding_states_the_scraps_numbers_the_controls_ci_and_the_notebook() -> None:
    from advslam.report import findings
    from advslam.report.stats import NON_NEGATIVE, mean_ci, prediction_interval

    noise = [0.010, 0.012, 0.011]
    found = list(findings.findings(_grid(0.05, noise)))
    assert len(found) == 1  # ATE only: every run tracked every frame
    f = found[0]
    ci, pi = mean_ci(noise, bounds=NON_NEGATIVE), prediction_interval(noise)
    assert (f.control.mean, f.control.low, f.control.high, f.control.n) == (ci.mean, ci.low, ci.high, 3)
    assert f.verdict == findings.BEYOND and f.notebook == "02_all_frames" and f.interval == pi
    assert f.sentence.startswith("FGSM ε = 0.1, All-frames, synthetic: ATE 0.05 m against noise ")
    assert (f"[{ci.low:.4g}, {ci.high:.4g}] m (3 seeds); 95 % of its single runs fall in "
            f"[{pi.low:.4g}, {pi.high:.4g}] m: **larger than noise**") in f.sentence
    assert "`02_all_frames`" in f.sentence


def test_readme_has_findings_paper_vs_project_and_limitations(tmp_path: Path) -> None:
    (tmp_path / "results.json").write_text(json.dumps(_grid(0.011, [0.010, 0.012, 0.011])))
    assert main(["report", "--out", str(tmp_path)]) == 0
    readme = (tmp_path / "README.md").read_text()
    for section in ("## Findings", "## Paper vs this project", "## Limitations"):
        assert section in readme
    assert "**no effect beyond noise** (`02_all_frames`)" in readme
    assert "Sequences run: synthetic (150 frames)" in readme
    assert "fr1_360 → fr1_rpy head200" in readme and "0.21 m · not run" in readme  # every paper cell shown
    assert "not available offline" not in readme


def test_every_cell_of_the_papers_tables_stands_beside_its_analogues_value(tmp_path: Path) -> None:
    import yaml

    from advslam.errors import DataError
    from advslam.report import paper

    ref = paper.load_reference()
    cells = [v for t in ref["tables"].values() for row in t["rows"].values()
             for v in [row["baseline"], *(x for s in ref["schedules"] for x in row[s])]]
    assert len(cells) == 2 * 5 * (1 + 3 * 5) and all(isinstance(v, (int, float)) for v in cells)
    assert set(ref["analogues"]) == set(ref["sequences"])
    results = _grid(0.011, [0.01, 0.012])
    for job in results["jobs"].values():  # the grid's runs on the analogue of fr1_desk
        for r in job["scraps"]["all_frames"]:
            r["sequence"] = "fr1_xyz_head150"
    df = paper.comparison_tables(results, ref)["table1_ate_m"]
    assert df.loc["All-frames, fr1_desk", "eps=0.1"] == "0.04 m · 0.011 m"
    assert df.loc["All-frames, fr1_desk", "here"] == "fr1_xyz_head150"
    assert df.loc["All-frames, fr1_360", "eps=0.1"] == f"0.39 m · {paper.NOT_RUN}"
    del ref["analogues"]["fr1_room"]
    (tmp_path / "ref.yaml").write_text(yaml.safe_dump(ref))
    with pytest.raises(DataError, match="ref.yaml: analogues: no entry for \\['fr1_room'\\]"):
        paper.load_reference(tmp_path / "ref.yaml")


def test_the_reference_is_a_faithful_copy_of_the_shared_paper_numbers(shared) -> None:
    import hashlib

    import yaml

    from advslam.report import paper

    shared = shared("paper/gkeka_published_results.yaml")
    ref = paper.load_reference()
    assert hashlib.sha256(shared.read_bytes()).hexdigest() == ref["source_sha256"]
    src = yaml.safe_load(shared.read_text())
    for name in ("table1_ate_m", "table2_untracked_pct"):
        assert ref["tables"][name]["rows"] == src[name]
    for name in ("table3_yolo", "table4_dxslam_untracked_pct", "text", "eps", "sequences"):
        assert ref[name] == src[name]


# ---- the batch's wall time, the clean spread, the break points ----------------------------------------------

def test_readme_states_the_batch_wall_time_and_where_the_time_went(tmp_path: Path) -> None:
    (tmp_path / "results.json").write_text(json.dumps(_grid(0.002, [0.001, 0.0012])))
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert "wall time unknown" in (tmp_path / "README.md").read_text()  # no batch.json: said, not invented
    jobs = [{"name": "02", "status": "done", "seconds": 600.0}, {"name": "10", "status": "done", "seconds": 1800.0}]
    (tmp_path / "batch.json").write_text(json.dumps({"params_file": "params/offline.yaml", "wall_seconds": 1500.0,
                                                     "workers": 2, "machine": "Linux x86_64 (2 cpus)",
                                                     "git_sha": "f" * 40, "started": "t", "jobs": jobs}))
    assert main(["report", "--out", str(tmp_path)]) == 0
    readme = (tmp_path / "README.md").read_text()
    assert "wall time 25.0 min" in readme and "40.0 min of notebook time" in readme
    assert "one uninterrupted batch" in readme and "(2 cpus) with 2 worker(s)" in readme
    assert readme.index("| 10 | `batch.json` | 30.0 |") < readme.index("| 02 | `batch.json` | 10.0 |")  # longest first
    # Resumed: the earlier invocation's record (batch.1.json) still says who ran job 02 and for how long.
    (tmp_path / "batch.json").rename(tmp_path / "batch.1.json")
    again = [{"name": "02", "status": "skipped", "seconds": 0.0}, {"name": "10", "status": "done", "seconds": 60.0}]
    (tmp_path / "batch.json").write_text(json.dumps({"wall_seconds": 61.0, "jobs": again}))
    assert main(["report", "--out", str(tmp_path)]) == 0
    readme = (tmp_path / "README.md").read_text()
    assert "`batch.1.json`" in readme and "1 skipped" in readme and "| 02 | `batch.1.json` | 10.0 |" in readme
    assert "| 10 | `batch.json` | 1.0 |" in readme  # the latest invocation that executed a job gives its minutes
    assert readme.count("one uninterrupted batch") == 1  # only the first invocation ran every job of its own
    # An interrupted invocation, or one that ran only some of the results' jobs, is no uninterrupted batch.
    first = json.loads((tmp_path / "batch.1.json").read_text())
    (tmp_path / "batch.1.json").write_text(json.dumps({**first, "interrupted": True}))
    assert main(["report", "--out", str(tmp_path)]) == 0
    readme = (tmp_path / "README.md").read_text()
    assert "one uninterrupted batch" not in readme and "(interrupted)" in readme
    (tmp_path / "batch.1.json").write_text(json.dumps({**first, "jobs": first["jobs"][1:]}))  # not job 02
    assert main(["report", "--out", str(tmp_path)]) == 0
    assert "one uninterrupted batch" not in (tmp_path / "README.md").read_text()


def test_clean_spread_table_gives_mean_ci_and_cv_per_sequence() -> None:
    import pandas as pd

    from advslam.report.build import spread_table

    ates = [0.010, 0.012, 0.011, 0.013, 0.009]
    df = pd.DataFrame({"sequence": "fr1_xyz", "ate_mean_origin_m": ates, "ate_rmse_se3_m": ates,
                       "untracked_pct": 0.0})
    t = spread_table(df)
    assert t.loc["fr1_xyz", "seeds"] == 5
    assert t.loc["fr1_xyz", "ate_mean_origin_m mean"] == pytest.approx(sum(ates) / 5)
    low, high = (float(x) for x in t.loc["fr1_xyz", "ate_mean_origin_m 95% CI"].split("–"))
    assert min(ates) <= low < sum(ates) / 5 < high <= max(ates)
    assert t.loc["fr1_xyz", "ate_mean_origin_m cv %"] == pytest.approx(100 * pd.Series(ates).std() / (sum(ates) / 5))


def test_an_adaptive_schedule_is_also_set_against_its_schedule_control() -> None:
    from advslam.report import findings

    def row(run, method, schedule, ate, seed=0):
        return {"sequence": "fr1_xyz", "run": run, "method": method, "eps": 0.1, "seed": seed, "schedule": schedule,
                "surrogate": "tflite:m", "ate_mean_origin_m": ate, "untracked_pct": 0.0, "attacked_frac": 0.4}
    rows = [row("base", "none", "all", 0.01), row("ta", "fgsm", "time", 0.05)]
    rows += [row(f"n{s}", "noise", "time", 0.01 + s / 1000, s) for s in range(5)]
    rows += [row(f"r{s}", "fgsm", "random", 0.02 + s / 1000, s) for s in range(5)]
    results = {"jobs": {"04": {"notebook": "04_time_adaptive", "parameters": {}, "scraps": {"time_adaptive": rows}}}}
    found = list(findings.findings(results))
    assert [f.control_name for f in found] == ["noise", "random frames"]  # the random-frames runs are no attack
    assert all(f.verdict == findings.BEYOND for f in found) and found[1].control.n == 5
    assert "against random frames" in found[1].sentence and "larger than random frames" in found[1].sentence


def test_findings_state_their_calibration_larger_against_smaller_and_the_random_weights_control() -> None:
    from advslam.report import findings

    def row(run, method, sur, ate, seed=0, eps=0.1):
        return {"sequence": "s", "run": run, "method": method, "eps": eps, "seed": seed, "surrogate": sur,
                "ate_mean_origin_m": ate, "untracked_pct": 0.0, "attacked_frac": 1.0}
    rows = [row("b", "none", "-", 0.01, eps=0.0), row("f", "fgsm", "tflite:m", 0.05),
            row("r", "fgsm", "random:m", 0.05)]
    rows += [row(f"n{s}", "noise", "-", 0.02 + s / 1000, s) for s in range(5)]
    rows += [row("f2", "fgsm", "tflite:m", 0.001, eps=0.2)] + [row(f"m{s}", "noise", "-", 0.02 + s / 1000, s, 0.2)
                                                               for s in range(5)]
    results = {"jobs": {"02": {"notebook": "02_all_frames", "parameters": {}, "scraps": {"all_frames": rows}}}}
    text = "\n".join(findings.findings_markdown(results))
    assert "2 × larger and 1 × smaller than noise of 3" in text
    assert "larger than noise 1 × of 1" in text


def test_time_adaptive_example_compares_all_frames_only_on_the_same_frames() -> None:
    from advslam.report.paper import headline_lines, load_reference

    def job(nb, scrap, schedule, frames, ate):
        rows = [{"sequence": "fr1_xyz", "run": "a", "method": "fgsm", "eps": 0.1, "seed": 0, "surrogate": "tflite:m",
                 "schedule": schedule, "ate_mean_origin_m": ate, "untracked_pct": 0.0, "attacked_frac": 0.5}]
        return {"notebook": nb, "parameters": {"sequence": "fr1_xyz", "frames": frames}, "scraps": {scrap: rows}}
    ref = load_reference()
    same = {"jobs": {"02": job("02_all_frames", "all_frames", "all", 60, 0.02),
                     "04": job("04_time_adaptive", "time_adaptive", "time", 60, 0.01)}}
    assert "against 0.02 m All-frames" in "\n".join(headline_lines(same, ref))
    other = {"jobs": {**same["jobs"], "02": job("02_all_frames", "all_frames", "all", 150, 0.03)}}
    line = "\n".join(headline_lines(other, ref))
    assert "not run on the same first 60 frames (on first 150 frames: 0.03 m)" in line


def test_findings_quote_the_verdicts_of_the_break_points_white_box_and_features_notebooks() -> None:
    from advslam.report import findings

    said = ["fr1_rpy_head200, orbslam2 / xfeat, whitebox: ε* = 0.031 ..."]
    results = {"jobs": {"10": {"notebook": "10_breakpoints", "parameters": {}, "scraps": {"conclusion": said}},
                        "02": {"notebook": "02_all_frames", "parameters": {},
                               "scraps": {"conclusion": ["not quoted: its runs are findings of their own"]}}}}
    text = "\n".join(findings.findings_markdown(results))
    assert f"- {said[0]} (`10_breakpoints`)" in text and "not quoted" not in text


def test_runs_of_two_slam_profiles_are_never_pooled() -> None:
    from advslam.report import findings
    from advslam.report.build import eps_table

    results = _grid(0.05, [0.010, 0.012, 0.011])
    rows = results["jobs"]["02"]["scraps"]["all_frames"]
    other = [{**r, "profile": "orbslam2", "ate_mean_origin_m": r["ate_mean_origin_m"] * 2} for r in rows]
    results["jobs"]["02"]["scraps"]["all_frames"] = [{**r, "profile": "full"} for r in rows] + other
    found = [f for f in findings.findings(results) if f.metric == "ate_mean_origin_m"]
    assert sorted(f.condition for f in found) == ["FGSM ε = 0.1, All-frames, full profile",
                                                  "FGSM ε = 0.1, All-frames, orbslam2 profile"]
    table = eps_table(pd.DataFrame(results["jobs"]["02"]["scraps"]["all_frames"]), "ate_mean_origin_m")
    assert list(table.index) == ["synthetic · orbslam2", "synthetic · full"]  # the study's class first
    assert table.loc["synthetic · orbslam2", "eps=0.1"] == pytest.approx(0.1)
