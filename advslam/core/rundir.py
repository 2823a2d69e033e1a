"""Run output directories: staged beside the target, renamed into place whole, never clobbering a user's files.

A run writes into ``.NAME.partial-XXXX`` next to ``--out NAME`` and renames it into place only when every
output exists, so ``--out`` holds either the previous finished run or the new one, never a mixture. An
existing ``--out`` is replaced only when it is recognisably a previous run of this tool: nothing in it but the
outputs a run writes. The working directory, its parents and the home directory are refused outright. A failed
run's partial directory is kept for diagnosis and removed when the same run starts again.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from advslam.errors import ConfigError
from advslam.core.provenance import umask_mode

logger = logging.getLogger(__name__)

PARTIAL = ".partial-"


def check_output_dir(out_dir: str | Path, outputs: Iterable[str]) -> Path:
    """``out_dir`` resolved, or a ConfigError saying why it cannot receive a run (before any work is done).

    ``outputs`` are the names a run writes (files or directories); a directory holding anything else is not
    a previous run and is left alone.
    """
    out = Path(out_dir).expanduser()
    resolved = out.resolve()
    cwd, home = Path.cwd().resolve(), Path.home().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise ConfigError(f"--out {out_dir} is the working directory or one of its parents; a run replaces its "
                          "output directory whole, so give it a directory of its own (e.g. --out out/run1)")
    if resolved == home:
        raise ConfigError(f"--out {out_dir} is the home directory; give the run a directory of its own")
    if resolved.exists() and not resolved.is_dir():
        raise ConfigError(f"--out {out_dir} exists and is not a directory; give a directory path")
    if resolved.is_dir():
        known = set(outputs)
        foreign = sorted(p.name for p in resolved.iterdir() if p.name not in known)
        if foreign:
            shown = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
            raise ConfigError(f"--out {out_dir} exists and holds files that are not a previous run's outputs "
                              f"({shown}); a run replaces its output directory whole, so pick a new or empty "
                              "directory, or move those files away")
    return resolved


def clean_partials(out: Path) -> None:
    """Remove the partial directories earlier, failed or killed runs left for ``out``."""
    if not out.parent.is_dir():
        return
    for stale in out.parent.glob(f".{out.name}{PARTIAL}*"):
        if stale.is_dir():
            logger.info("removing %s, left by an earlier run that did not finish", stale)
            shutil.rmtree(stale, ignore_errors=True)


def _replace(tmp: Path, out: Path) -> None:
    """Put ``tmp`` where ``out`` is: the old run is moved aside first, so ``out`` is never half of each."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
        os.rmdir(old)
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged(out_dir: str | Path, outputs: Iterable[str]) -> Iterator[Path]:
    """A fresh partial directory to write a run into; on success it replaces ``out_dir`` whole.

    On an error the partial directory is kept (its path logged) and ``out_dir`` is untouched.
    """
    outputs = tuple(outputs)
    out = check_output_dir(out_dir, outputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_partials(out)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}{PARTIAL}"))
    umask_mode(tmp)
    try:
        yield tmp
        _replace(tmp, out)
    except BaseException:
        logger.error("run failed; its partial outputs are kept in %s (removed on the next run)", tmp)
        raise
