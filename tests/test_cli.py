"""The ``advslam`` command turns operating-system errors into one line naming the path (exit 2), and lets
programming errors through as tracebacks."""

from __future__ import annotations

import errno

import pytest

from advslam.cli import main


def test_output_under_a_file_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert main(["synth", str(blocker / "seq"), "--frames", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocker) in err[0] and "Traceback" not in err[0]
    assert err[0].startswith("advslam synth: error:")


@pytest.mark.parametrize("code,hint", [(errno.EROFS, "writable"), (errno.EACCES, "writable"),
                                       (errno.ENOSPC, "free space")])
def test_os_errors_name_the_path_and_what_to_do(monkeypatch, capsys, code, hint):
    import advslam.data.download as download

    def fail(seq, to, mirror=None):
        raise OSError(code, "simulated", "/some/cache/dir/file.tgz")

    monkeypatch.setattr(download, "download_tum", fail)
    assert main(["download", "fr1_xyz", "--to", "/some/cache/dir"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/some/cache/dir/file.tgz" in err[0] and hint in err[0]


def test_programming_errors_are_not_swallowed(monkeypatch):
    import advslam.data.download as download

    def bug(seq, to, mirror=None):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(download, "download_tum", bug)
    with pytest.raises(ZeroDivisionError):
        main(["download", "fr1_xyz"])


def test_the_options_that_select_the_attacked_system_are_one_group_of_slam_baseline_and_attack():
    from advslam.cli import build_parser
    from advslam.slam.cli import system_overrides

    parser = build_parser()
    extra = {"attack": ["--method", "noise", "--eps", "0.1"]}
    for command in ("slam", "baseline", "attack"):
        args = parser.parse_args([command, "seq", "--out", "o", *extra.get(command, []), "--features", "orb",
                                  "--profile", "orbslam2", "--global-shutter"])
        assert args.features == "orb" and system_overrides(args) == {"profile": "orbslam2", "rolling_shutter": False}
        defaults = parser.parse_args([command, "seq", "--out", "o", *extra.get(command, [])])
        assert system_overrides(defaults) == {}  # a default run keeps the run key it had before the options
