"""The code version that keys cached runs: it follows the code that computes results, not its wording."""

from __future__ import annotations

import textwrap
from pathlib import Path

from advslam.core.runkey import code_version, sources_version

MODULE = '''\
"""A module that computes a result."""

SCALE = 2.0  #: the factor


class Step:
    """One step."""

    def run(self, x):
        """Scale x."""
        # a comment
        return SCALE * x


def empty():
    """Only a docstring."""
'''


def _package(root: Path, module: str = MODULE, cli: str = "print('hi')\n") -> Path:
    (root / "slam").mkdir(parents=True, exist_ok=True)
    (root / "slam" / "step.py").write_text(module)
    (root / "slam" / "cli.py").write_text(cli)  # a presentation module: never part of the version
    (root / "experiment.py").write_text("from slam.step import Step\n")
    return root


SOURCES = ("slam", "experiment.py")


def test_rewording_comments_and_docstrings_keeps_the_version(tmp_path):
    base = sources_version(_package(tmp_path / "a"), SOURCES)
    reworded = (MODULE.replace("A module that computes a result.", "Reworded.")
                .replace("#: the factor", "#: a different comment").replace("Scale x.", "Multiply.")
                .replace("# a comment", "# another").replace("Only a docstring.", "Still only a docstring."))
    assert sources_version(_package(tmp_path / "b", reworded), SOURCES) == base
    assert sources_version(_package(tmp_path / "c", cli="print('bye')\n"), SOURCES) == base


def test_changing_the_code_changes_the_version(tmp_path):
    base = sources_version(_package(tmp_path / "a"), SOURCES)
    variants = {
        "constant": MODULE.replace("SCALE = 2.0", "SCALE = 2.5"),
        "expression": MODULE.replace("return SCALE * x", "return SCALE + x"),
        "a new statement": MODULE.replace('        # a comment\n', '        x = str(x) + "!"\n'),
        "a body behind a docstring": MODULE.replace('    """Only a docstring."""\n',
                                                    '    """Only a docstring."""\n    return 1\n'),
    }
    versions = {name: sources_version(_package(tmp_path / name.replace(" ", "_"), text), SOURCES)
                for name, text in variants.items()}
    assert all(v != base for v in versions.values()), versions
    assert len(set(versions.values())) == len(versions)
    extra = _package(tmp_path / "extra")
    (extra / "slam" / "more.py").write_text(textwrap.dedent("X = 1\n"))
    assert sources_version(extra, SOURCES) != base  # a package is read whole
    data = _package(tmp_path / "data")
    (data / "slam" / "vocab.npz").write_bytes(b"words")  # data a package ships counts as bytes
    with_data = sources_version(data, SOURCES)
    (data / "slam" / "vocab.npz").write_bytes(b"other words")
    retrained = sources_version(data, SOURCES)
    assert len({base, with_data, retrained}) == 3
    (data / "slam" / "__pycache__").mkdir()
    (data / "slam" / "__pycache__" / "step.cpython-311.pyc").write_bytes(b"bytecode")  # never counts
    assert sources_version(data, SOURCES) == retrained


def test_the_package_has_one_code_version():
    v = code_version()
    assert len(v) == 16 and int(v, 16) >= 0
    assert code_version() == v
