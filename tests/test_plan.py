"""``advslam batch --dry-run``: the grids notebooks run, the plan of a job, and the cost model's arithmetic.
(That the plan matches what the smoke notebooks actually ran is in tests/test_notebooks.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from advslam.attacks.config import AttackConfig
from advslam.batch import cost, plan
from advslam.batch.plan import JobPlan, PlannedRun
from advslam.errors import ConfigError
from advslam.study import grids

ROOT = Path(__file__).resolve().parents[1]
MNV2 = "tflite:mobilenet_v2_1.0_224_quant"


def test_grids_name_every_run_of_a_notebook_in_table_order() -> None:
    g = grids.all_frames(MNV2, [0.05, 0.1], [0, 1], [0.1], "native")
    assert list(g) == ["baseline", "fgsm 0.05", "noise 0.05 s0", "noise 0.05 s1", "fgsm 0.1", "noise 0.1 s0",
                       "noise 0.1 s1", "fgsm-random 0.1"]
    assert g["fgsm 0.1"] == AttackConfig(method="fgsm", surrogate=MNV2, eps=0.1, resolution="native")
    d = grids.depth(MNV2, 0.1, ["rgb", "depth", "rgbd"], [0.5, 2], [0], "native")
    assert [k for k in d if k.startswith("fgsm")] == ["fgsm rgb", "fgsm depth 0.5sigma", "fgsm depth 2sigma",
                                                     "fgsm rgbd 2sigma"]
    assert d["fgsm rgbd 2sigma"].depth_sigma == 2 and d["fgsm rgb"].depth_sigma is None


def _run(attack: AttackConfig, frames: int = 10, **kw) -> PlannedRun:
    return PlannedRun("grid", "synthetic", "orb", frames, 0, attack, **kw)


def test_gradients_are_counted_as_the_bank_keys_them() -> None:
    fgsm = [_run(AttackConfig(method="fgsm", surrogate=MNV2, eps=e)) for e in (0.05, 0.1, 0.3)]
    assert plan.gradient_count(fgsm) == 10  # one sign per frame serves every budget
    rate = _run(AttackConfig(method="fgsm", surrogate=MNV2, eps=0.1, schedule="rate", rate="1/3"))
    assert rate.attacked_frames() == [0, 3, 6, 9] and plan.gradient_count(fgsm + [rate]) == 10
    pgd = [_run(AttackConfig(method="pgd", surrogate=MNV2, eps=0.1, steps=4, targeted=True, seed=s)) for s in (0, 1)]
    assert plan.gradient_count(pgd) == 2 * 10 * 4  # a label draw per seed: entries of their own, steps each
    mi = [_run(AttackConfig(method="mifgsm", surrogate=MNV2, eps=0.1, steps=4, seed=s)) for s in (0, 1)]
    assert plan.gradient_count(mi) == 10 * 4  # nothing random: the seed does not key the entry
    rgbd = _run(AttackConfig(method="fgsm", surrogate=MNV2, eps=0.1, modality="rgbd", depth_sigma=2))
    assert plan.gradient_count([rgbd]) == 20 and plan.gradient_count(fgsm + [rgbd]) == 20  # + the depth image's
    noise = _run(AttackConfig(method="noise", eps=0.1))
    assert plan.gradient_count([noise]) == 0 and len(noise.attacked_frames()) == 10


def test_prediction_counts_shared_runs_and_gradients_once_and_schedules_the_jobs_in_order() -> None:
    cal = cost.Calibration(threads=1, device="cpu", job_s=12.0, run={"orb/full": [2.0, 0.5]}, attack_frame_s=0.1,
                           surrogate={f"{MNV2}@native": [1.0, 0.25]})
    clean, f1, f2 = (_run(AttackConfig()), _run(AttackConfig(method="fgsm", surrogate=MNV2, eps=0.1)),
                     _run(AttackConfig(method="fgsm", surrogate=MNV2, eps=0.3)))
    first, second = JobPlan("a", "02_all_frames", [clean, f1]), JobPlan("b", "02_all_frames", [clean, f1, f2])
    a, b = cost.predict([first, second], cal)
    run_s = 2.0 + 0.5 * 10
    assert a.seconds == pytest.approx(12.0 + 2 * run_s + 10 * 0.1 + 1.0 + 10 * 0.25)
    assert (a.new_runs, a.gradients) == (2, 10)
    assert (b.runs, b.new_runs, b.gradients) == (3, 1, 0)  # the clean run and the sign are a's
    assert b.seconds == pytest.approx(12.0 + run_s + 10 * 0.1 + 1.0)
    assert cost.makespan([5, 3, 3, 1], 2) == 6 and cost.makespan([5, 3, 3, 1], 1) == 12


def test_plans_read_the_notebooks_defaults_and_bound_the_adaptive_searches() -> None:
    nb = ROOT / "notebooks" / "10_breakpoints.ipynb"
    p = plan.plan_job("bp", nb, {"sequence": "synthetic", "frames": 8, "seeds": [0, 1], "profiles": ["vo"],
                                 "rel_tol": 3.0})
    from advslam.study.breakpoints import max_evaluations

    evals = max_evaluations(3.0)
    # per seed: the clean run and each of the three searches at its most budgets
    assert len(plan.unique(p.runs)) == 2 * (1 + 3 * evals)
    assert all(r.frames == 8 and dict(r.slam)["profile"] == "vo" for r in p.runs)
    assert any("most runs" in n for n in p.notes)
    with pytest.raises(ConfigError, match="no planner"):
        plan.plan_job("x", ROOT / "notebooks" / "nope.ipynb", {})


def test_a_dry_run_prints_the_table_from_a_cached_calibration(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("ADVSLAM_CACHE", str(tmp_path / "cache"))
    params = tmp_path / "p.yaml"
    params.write_text(f"notebooks: {ROOT / 'notebooks'}\njobs:\n"
                      "  - notebook: 02_all_frames\n"
                      "    parameters: {sequence: synthetic, frames: 10, features: orb, eps_list: [0.1, 0.3],\n"
                      "                 noise_seeds: [0], random_eps: [], ransac_seeds: [0], profiles: [full]}\n"
                      "  - notebook: 03_rate\n"
                      "    parameters: {sequence: synthetic, frames: 10, features: orb, rates: ['1'],\n"
                      "                 noise_seeds: []}\n")
    from advslam.study.notebook import resolve_surrogate

    mnv2 = resolve_surrogate("default")
    cal = cost.Calibration(threads=2, device="cpu", job_s=12.0, run={"orb/full": [2.0, 0.5]}, attack_frame_s=0.1,
                           surrogate={f"{mnv2}@native": [1.0, 0.25]})
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    cost.save_calibration(cal)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "batch.json").write_text(json.dumps(
        {"git_sha": "abc1234", "params_file": "params/p.yaml",
         "jobs": [{"name": "03_rate", "status": "done", "seconds": 30.0}]}))
    lines: list[str] = []
    s = cost.dry_run(params, tmp_path / "out", workers=1, log=lines.append)
    text = "\n".join(lines)
    assert "calibrating" not in text  # everything came from the cache
    # 02: baseline, FGSM and noise at 2 budgets, and the clean spread's seed-0 run (the baseline itself);
    # 03: its baseline is 02's and its FGSM on every frame a run of its own, on 02's gradients
    assert [(j["name"], j["runs"], j["new_runs"], j["gradients"]) for j in s["per_job"]] == [
        ("02_all_frames", 6, 5, 10), ("03_rate", 2, 1, 0)]
    assert s["per_job"][1]["measured_s"] == 30.0 and "commit abc1234" in text
    assert s["per_job"][1]["predicted_s"] == pytest.approx(12.0 + 2.0 + 0.5 * 10 + 10 * 0.1 + 1.0)
    assert cost.measured_seconds(tmp_path / "out", "params/other.yaml") == ({}, None)  # another file's jobs


def test_batch_device_sets_every_notebooks_device_and_is_checked(tmp_path: Path) -> None:
    from advslam.batch.params import load_config

    params = tmp_path / "p.yaml"
    params.write_text(f"notebooks: {ROOT / 'notebooks'}\ndefaults: {{device: cuda}}\njobs:\n"
                      "  - notebook: 02_all_frames\n  - notebook: 11_whitebox_transfer\n")
    assert {j.parameters["device"] for j in load_config(params).jobs} == {"cuda"}
    assert {j.parameters["device"] for j in load_config(params, overrides={"device": "cpu"}).jobs} == {"cpu"}
    with pytest.raises(ConfigError, match="the command line.*device = 3"):
        load_config(params, overrides={"device": 3})


def test_the_calibrations_cold_cache_leaves_each_variable_as_it_was(tmp_path: Path, monkeypatch) -> None:
    import os

    from advslam.batch.runner import environ

    monkeypatch.setenv("ADVSLAM_CACHE", "/somewhere")
    monkeypatch.delenv("ADVSLAM_UNSET_HERE", raising=False)
    with environ({"ADVSLAM_CACHE": str(tmp_path), "ADVSLAM_UNSET_HERE": "1"}):
        assert os.environ["ADVSLAM_CACHE"] == str(tmp_path)
    assert os.environ["ADVSLAM_CACHE"] == "/somewhere" and "ADVSLAM_UNSET_HERE" not in os.environ
