"""What identifies a run's result: its parameters, the content of its frames and models, and the code version.

A finished run is reused only when all of these match, so replacing an image, a model file at the same path,
or the code that computes results makes the next run recompute instead of serving stale numbers.

- Frames: the sha256 of every RGB and depth image the run reads (and the list files). Hashing is memoised in
  the process by (path, size, mtime_ns), so a notebook grid of 50 runs on one sequence hashes it once; a file
  rewritten with the same size and mtime within one process would be missed, a trade-off for speed.
- Models: a spec's ``KIND:PATH[:PATH]`` parts that name files are hashed (TFLite, darknet, ONNX weights).
- Code: :func:`code_version` hashes the code of the modules that compute results (not the CLI, report or
  figure code; their syntax trees, so comments and docstrings do not count) with the versions of the
  libraries that do the numerical work.
"""

from __future__ import annotations

import ast
import hashlib
import re
import sys
from functools import lru_cache
from pathlib import Path

import advslam
from advslam.core.provenance import package_versions, sha256_file

#: Package modules whose code decides a run's numbers (paths relative to the package).
RESULT_SOURCES = ("slam", "attacks", "defenses", "detect", "data", "eval", "study/experiment.py", "core/rundir.py",
                  "core/runkey.py")
#: Modules inside those that only present results.
_PRESENTATION = ("cli.py", "draw.py", "download.py")


@lru_cache(maxsize=None)
def _file_sha(path: str, size: int, mtime_ns: int, inode: int, ctime_ns: int) -> str:
    return sha256_file(path)


def file_sha256(path: str | Path) -> str:
    """sha256 of a file, memoised by (path, size, mtime, inode, ctime): a file replaced atomically (a new inode)
    within the clock's tick is hashed again."""
    st = Path(path).stat()
    return _file_sha(str(Path(path).resolve()), st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns)


def frames_sha256(seq) -> str:
    """Content hash of the frames a :class:`~advslam.data.tum.TumSequence` (or slice) yields, in order."""
    h = hashlib.sha256()
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "camera.json"):
        p = Path(seq.root) / name
        if p.is_file():
            h.update(f"{name}:{file_sha256(p)}".encode())
    for rgb, depth in seq.image_paths():
        h.update(f"{file_sha256(rgb)}{file_sha256(depth)}".encode())
    return h.hexdigest()


def spec_sha256(spec: str | None) -> str | None:
    """Content hash of the files a model spec names (``tflite:PATH``, ``darknet:CFG:WEIGHTS``, ``onnx:PATH``);
    the spec itself when it names no file (``timm:NAME``, ``random:NAME``, ``feature:xfeat``, ``oracle``)."""
    if not spec:
        return None
    h = hashlib.sha256(spec.encode())
    # Nested specs (ensemble:A+B, midlayer:SPEC@LAYER) name files at any depth: every part is checked.
    for part in re.split(r"[:+@]", spec)[1:]:
        if part and Path(part).expanduser().is_file():
            h.update(file_sha256(Path(part).expanduser()).encode())
    return h.hexdigest()


def _behaviour(source: bytes, name: str) -> bytes:
    """A module's code as Python runs it: its syntax tree without comments and docstrings, so that a commit
    that only rewords them keeps every cached run (hashed bytes would recompute hours of runs for it)."""
    tree = ast.parse(source, filename=name)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                node.body = node.body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


def sources_version(root: Path, sources=RESULT_SOURCES) -> str:
    """sha256 (first 16 hex) of the code of ``sources`` under ``root`` (modules, or packages read whole, less
    the presentation modules), of the data files the packages ship (e.g. the loop closer's vocabularies, as
    bytes) and of the Python that parses the code (the tree's form is Python's)."""
    h = hashlib.sha256(f"python {sys.version_info.major}.{sys.version_info.minor}".encode())
    for entry in sources:
        path = root / entry
        files = sorted(f for f in path.rglob("*") if f.is_file() and "__pycache__" not in f.parts) \
            if path.is_dir() else [path]
        for f in files:
            if f.name in _PRESENTATION:
                continue
            h.update(f.relative_to(root).as_posix().encode())
            data = f.read_bytes()
            h.update(_behaviour(data, str(f)) if f.suffix == ".py" else data)
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def code_version() -> str:
    """The version of the code that computes results (:func:`sources_version` of the package) plus the
    numerical libraries' versions (first 16 hex)."""
    h = hashlib.sha256(sources_version(Path(advslam.__file__).parent).encode())
    versions = package_versions()
    for name in sorted(versions):
        h.update(f"{name}=={versions[name]}".encode())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def package_version() -> str:
    """:func:`code_version` widened to every module of the package (first 16 hex): what an executed notebook's
    scraps and figures depend on (the notebooks also compute with ``study``, ``stats``, ``breakpoints`` and
    ``whitebox`` and draw with ``figures``), so a batch keys its finished notebooks on it."""
    h = hashlib.sha256(code_version().encode())
    h.update(sources_version(Path(advslam.__file__).parent, (".",)).encode())
    return h.hexdigest()[:16]
