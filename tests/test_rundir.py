"""Output directories: a run never deletes files it did not write, and never leaves a half-written result."""

from __future__ import annotations

import json
import os

import pytest

from advslam.errors import ConfigError
from advslam.core.rundir import check_output_dir, staged

OUTPUTS = ("metrics.json", "frames.csv")


def test_a_directory_with_foreign_files_is_refused_and_kept(tmp_path):
    out = tmp_path / "x"
    out.mkdir()
    (out / "keep.tex").write_text("hi")
    with pytest.raises(ConfigError, match="keep.tex"):
        with staged(out, OUTPUTS):
            pass
    assert (out / "keep.tex").read_text() == "hi"


@pytest.mark.parametrize("where", ["cwd", "parent", "home"])
def test_working_directory_its_parents_and_home_are_refused(tmp_path, monkeypatch, where):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    target = {"cwd": ".", "parent": "..", "home": str(tmp_path / "home")}[where]
    with pytest.raises(ConfigError, match="working directory|home directory"):
        check_output_dir(target, OUTPUTS)


def test_out_naming_a_file_is_refused(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ConfigError, match="not a directory"):
        check_output_dir(f, OUTPUTS)


def test_a_previous_run_is_replaced_whole_and_a_failed_run_leaves_it(tmp_path):
    out = tmp_path / "run"
    with staged(out, OUTPUTS) as tmp:
        (tmp / "metrics.json").write_text(json.dumps({"v": 1}))
        (tmp / "frames.csv").write_text("old")
    with pytest.raises(RuntimeError):
        with staged(out, OUTPUTS) as tmp:
            (tmp / "frames.csv").write_text("new, partial")
            raise RuntimeError("crash mid-run")
    assert (out / "frames.csv").read_text() == "old"  # never a new frames.csv beside an old metrics.json
    partials = [p for p in tmp_path.iterdir() if p.name.startswith(".run.partial-")]
    assert len(partials) == 1  # kept for diagnosis ...
    with staged(out, OUTPUTS) as tmp:
        (tmp / "metrics.json").write_text(json.dumps({"v": 2}))
    assert json.loads((out / "metrics.json").read_text()) == {"v": 2}
    assert not (out / "frames.csv").exists()
    assert sorted(os.listdir(tmp_path)) == ["run"]  # ... and removed by the next run


def test_slam_cli_rerun_that_fails_keeps_the_previous_outputs(xyz_head, tmp_path, monkeypatch, capsys):
    import advslam.slam.system as system
    from advslam.cli import main

    out = tmp_path / "slam"
    argv = ["slam", str(xyz_head), "--features", "orb", "--max-frames", "6", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def crash(self, frame, extracted=None):
        raise system.SlamError("injected failure")

    monkeypatch.setattr(system.Slam, "process", crash)
    assert main(argv) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_attack_cli_refuses_a_user_directory(xyz_head, tmp_path, capsys):
    from advslam.cli import main

    out = tmp_path / "x"
    out.mkdir()
    (out / "keep.tex").write_text("hi")
    code = main(["attack", str(xyz_head), "--method", "noise", "--eps", "0.05", "--max-frames", "3",
                 "--features", "orb", "--out", str(out), "--no-progress"])
    assert code == 2 and "keep.tex" in capsys.readouterr().err
    assert (out / "keep.tex").read_text() == "hi"
