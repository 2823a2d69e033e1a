"""A batch's parameter file, read and checked before any job runs.

A parameter file (``params/*.yaml``) is::

    description: free text
    notebooks: notebooks          # where the notebooks live (default: the package's own notebooks/)
    download: [fr1_desk, ...]     # TUM sequences ``--download`` fetches into data/ first (optional)
    defaults: {frames: 150, ...}  # given to every job whose notebook declares that parameter
    jobs:
      - notebook: 02_all_frames
        name: 02_all_frames_fr1_desk   # optional; default: the notebook name (+ "_2", ... if repeated)
        parameters: {sequence: fr1_desk}

Every parameter must be declared in the notebook's ``parameters`` cell (papermill's ``inspect_notebook``) and
have the type that cell annotates (``frames: Optional[int] = 150``; checked with pydantic, strictly: ``ten``
is no int and ``"5"`` no float), so a misspelt key or a wrong value is one :class:`ConfigError` naming the
file, the job and the parameter before anything runs, not a ``ValueError`` from inside a notebook an hour in.
A relative ``notebooks:`` is read against the parameter file's directory; without one, or with
``--notebooks DIR``, the notebooks are found wherever the parameter file is kept.
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from advslam.core.paths import NOTEBOOKS
from advslam.core.provenance import sha256_file, sha256_json
from advslam.core.runkey import package_version
from advslam.errors import ConfigError

TOP_KEYS = {"description", "notebooks", "download", "defaults", "jobs"}
JOB_KEYS = {"notebook", "name", "parameters"}


@dataclass
class Job:
    """One notebook execution."""

    name: str
    notebook: Path
    parameters: dict[str, Any]
    key: str = ""  #: sha256 of (notebook source, parameters, package version)

    def output(self, out: Path) -> Path:
        return Path(out) / "notebooks" / f"{self.name}.ipynb"


@dataclass
class BatchConfig:
    path: Path
    description: str
    notebooks_dir: Path
    download: list[str]
    defaults: dict[str, Any]
    jobs: list[Job] = field(default_factory=list)


#: The names a parameters cell's annotations may use (papermill reports each annotation as written).
_ANNOTATION_NAMES = {"int": int, "float": float, "str": str, "bool": bool, "list": list, "dict": dict,
                     "tuple": tuple, "None": None, "Optional": typing.Optional, "Union": typing.Union,
                     "Any": Any}


def _annotated_type(annotation: str | None):
    """The type of a parameters cell's annotation (``Optional[int]``, ``list[float]``, ``str | None``), or
    None when it has none or one outside the plain types this checks (the notebook then checks it)."""
    if not annotation or annotation == "None":
        return None
    try:
        return eval(annotation, {"__builtins__": {}}, dict(_ANNOTATION_NAMES))  # names only, no calls
    except Exception:
        return None


def check_value(where: str, name: str, value: Any, declared: dict) -> None:
    """``value`` of parameter ``name`` against the type its notebook annotates; one ConfigError if it is not."""
    from pydantic import TypeAdapter, ValidationError

    annotation = declared.get("inferred_type_name")
    tp = _annotated_type(annotation)
    if tp is None:
        return
    try:
        TypeAdapter(tp).validate_python(value, strict=True)
    except ValidationError as exc:
        err = exc.errors()[0]
        at = "".join(f"[{i}]" for i in err["loc"] if isinstance(i, int))
        raise ConfigError(f"{where}: parameter {name}{at} = {value!r} is not {annotation} "
                          f"({err['msg'].lower()}; the notebook declares {name}: {annotation} = "
                          f"{declared.get('default')})") from None


def notebook_parameters(path: Path) -> dict[str, Any]:
    """The parameters a notebook declares in its ``parameters`` cell (name -> papermill's description); read
    once per process for each version of the file (the batch's checks and ``--dry-run``'s planner both ask)."""
    path = Path(path)
    try:
        return dict(_inspect(str(path.resolve()), path.stat().st_mtime_ns))
    except Exception as exc:  # papermill raises bare ValueError/JSON errors for unreadable notebooks
        raise ConfigError(f"{path}: cannot read its parameters cell ({exc})") from exc


@functools.lru_cache(maxsize=64)
def _inspect(path: str, mtime_ns: int) -> dict[str, Any]:
    import papermill

    return dict(papermill.inspect_notebook(path))


def load_config(path: str | Path, out: str | Path = "reports", notebooks: str | Path | None = None,
                overrides: dict[str, Any] | None = None) -> BatchConfig:
    """Read and validate a parameter file; jobs get their defaults, automatic parameters and hashes.
    ``notebooks``: the directory of the notebooks the jobs name, over the file's ``notebooks:`` (read against
    the file's directory) and the package's own ``notebooks/``. ``overrides`` (the command line's, e.g.
    ``--device``) replace the file's value of a parameter in every job whose notebook declares it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameter file {path} not found (see params/*.yaml)")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping with 'jobs' (and optional 'defaults'), got "
                          f"{type(doc).__name__}")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}; allowed: {sorted(TOP_KEYS)}")
    if notebooks is not None:
        nb_dir = Path(notebooks).expanduser().resolve()
    elif doc.get("notebooks"):
        nb_dir = (path.resolve().parent / Path(doc["notebooks"]).expanduser()).resolve()
    else:
        nb_dir = NOTEBOOKS
    if not nb_dir.is_dir():
        raise ConfigError(f"{path}: notebook directory {nb_dir} does not exist; give --notebooks DIR or "
                          "'notebooks:' in the file")
    defaults = doc.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f"{path}: 'defaults' must be a mapping of parameter -> value")
    download = doc.get("download") or []
    if not isinstance(download, list) or not all(isinstance(s, str) for s in download):
        raise ConfigError(f"{path}: 'download' must be a list of TUM sequence names (e.g. fr1_desk)")
    jobs_doc = doc.get("jobs")
    if not isinstance(jobs_doc, list) or not jobs_doc:
        raise ConfigError(f"{path}: 'jobs' must be a non-empty list of {{notebook, parameters}} entries")

    cfg = BatchConfig(path, str(doc.get("description", "")), nb_dir, download, defaults)
    code = package_version()
    available = sorted(p.stem for p in nb_dir.glob("*.ipynb"))
    declared_cache: dict[str, dict] = {}
    used_defaults: set[str] = set()
    names: dict[str, int] = {}
    for i, job in enumerate(jobs_doc):
        where = f"{path}: jobs[{i}]"
        if not isinstance(job, dict):
            raise ConfigError(f"{where}: expected a mapping with 'notebook' and 'parameters'")
        bad = set(job) - JOB_KEYS
        if bad:
            raise ConfigError(f"{where}: unknown key(s) {sorted(bad)}; allowed: {sorted(JOB_KEYS)}")
        nb = job.get("notebook")
        if not isinstance(nb, str) or not nb:
            raise ConfigError(f"{where}: 'notebook' is missing")
        stem = Path(nb).stem
        nb_path = nb_dir / f"{stem}.ipynb"
        if not nb_path.is_file():
            raise ConfigError(f"{where}: unknown notebook {nb!r}; available in {nb_dir}: {available}")
        if stem not in declared_cache:
            declared_cache[stem] = notebook_parameters(nb_path)
        declared = declared_cache[stem]
        params = job.get("parameters") or {}
        if not isinstance(params, dict):
            raise ConfigError(f"{where}: 'parameters' must be a mapping")
        bad = set(params) - set(declared)
        if bad:
            raise ConfigError(f"{where}: notebook {stem} has no parameter(s) {sorted(bad)}; "
                              f"its parameters cell declares {sorted(declared)}")
        name = str(job.get("name") or stem)
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:
            if job.get("name"):
                raise ConfigError(f"{where}: job name {name!r} is used twice")
            name = f"{name}_{names[name]}"
        merged = {k: v for k, v in defaults.items() if k in declared}
        used_defaults |= set(merged)
        merged.update(params)
        given = {k: v for k, v in (overrides or {}).items() if k in declared}
        merged.update(given)
        for k, v in merged.items():
            origin = "the command line" if k in given else "parameters" if k in params else "defaults"
            check_value(f"{where} ({name}, {origin})", k, v, declared[k])
        auto = {"figures_dir": str(Path(out) / "figures" / name), "runs_dir": str(Path(out) / "runs")}
        merged.update({k: v for k, v in auto.items() if k in declared and k not in merged})
        key = sha256_json({"notebook": sha256_file(nb_path), "parameters": merged, "code": code})
        cfg.jobs.append(Job(name, nb_path, merged, key))
    unused = set(defaults) - used_defaults
    if unused:
        raise ConfigError(f"{path}: default(s) {sorted(unused)} are declared by none of the jobs' notebooks "
                          "(misspelt?)")
    return cfg
