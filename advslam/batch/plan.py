"""What a batch job will run, before it runs: its SLAM runs, their frames and the gradients they need.

``advslam batch PARAMS --dry-run`` reads each job's parameters (the notebook's defaults, the file's defaults,
the job's own) and asks the notebook's planner for its runs. The planners call the functions the notebooks
call (:mod:`advslam.study.grids`, :func:`advslam.study.whitebox.attacks`, the break-point search's bound), so
what is planned is what runs. A run is named by what decides its run directory (sequence, front end, frames,
attack, SLAM options, and which notebook family lays out its directories), so a run two jobs share is counted
once, as the run cache will run it once; a gradient is named by what keys the perturbation bank (surrogate,
resolution, frame, and every attack parameter but FGSM's budget), so the gradients of an FGSM at five budgets
are counted once.

Where a notebook decides as it goes, the plan is an upper bound and says so: the break-point search's
bisection (every search assumed to run its most steps), Time-Adaptive and Spatially-Adaptive schedules (every
frame assumed attacked).
"""

from __future__ import annotations

import ast
import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from advslam.attacks.config import AttackConfig
from advslam.errors import ConfigError
from advslam.study import grids
from advslam.study.notebook import resolve_surrogate

#: Frames assumed for a sequence that is not on disk (not downloaded yet) and runs whole: TUM fr1_xyz has 798.
UNKNOWN_LENGTH = 800


@dataclass(frozen=True)
class PlannedRun:
    """One SLAM run a job asks for."""

    family: str  #: whose directory layout holds it (``grid``, ``breakpoints``, ``whitebox``): shared within one
    sequence: str
    features: str
    frames: int
    start: int
    attack: AttackConfig
    slam: tuple = ()  #: SLAM overrides as sorted (name, value) pairs (profile, RANSAC seed)

    @property
    def profile(self) -> str:
        from advslam.slam.config import SlamConfig

        return dict(self.slam).get("profile", SlamConfig().profile)

    def attacked_frames(self) -> list[int]:
        """The frame indices the schedule attacks (all of them where it decides as it goes: an upper bound)."""
        a = self.attack
        frames = range(self.start, self.start + self.frames)
        if a.method == "none":
            return []
        if a.schedule == "rate" and a.rate is not None:
            from advslam.attacks.schedules import FrameRate

            rate = FrameRate(a.rate, a.phase or 0)
            return [i for i in frames if rate.decide(i, None).attack]
        if a.schedule == "random" and a.count is not None:
            return list(frames)[: int(a.count)]
        return list(frames)

    def gradient_keys(self) -> set[tuple]:
        """``(surrogate, resolution, attack key, image, frame)`` for every bank entry this run needs; ``image`` is
        ``rgb`` or ``depth`` (a depth attack perturbs a rendered depth image). Each costs ``gradients_per_key``."""
        a = self.attack
        if not a.needs_surrogate:
            return set()
        # the surrogate is the key's first part, named as the bank names it (_surrogate_id), not as spelled here
        skip = {"label", "modality", "depth_sigma", "schedule", "rate", "count", "signal", "window", "detector",
                "surrogate"}
        if a.method == "fgsm":
            skip.add("eps")  # one sign serves every budget
        # The seed keys an entry only where it draws something (advslam.attacks.pgd: a random start, input
        # diversity; a target label per frame).
        defense = dict(self.slam).get("defense")
        randomized_defense = bool(a.adaptive and defense and _randomized(defense))
        if not (a.targeted or a.random_start or a.method in ("difgsm", "tifgsm") or randomized_defense):
            skip.add("seed")  # (an adaptive attack's EOT draws are seeded too)
        key = tuple(sorted((k, repr(v)) for k, v in dataclasses.asdict(a).items() if k not in skip))
        if a.adaptive:  # the surrogate is taken through the SLAM's defense: another bank entry per defense
            key += (("defense", _canonical(defense)),)
        if a.warm_start:  # each frame's entry chains from the previous attacked frame's, from the run's start on
            key += (("start", self.start), ("schedule", a.schedule, a.rate, a.phase, a.count, a.window, a.signal,
                                            a.detector))
        images = {"rgb": ("rgb",), "depth": ("depth",), "rgbd": ("rgb", "depth")}[a.modality]
        return {(_surrogate_id(a.surrogate), a.resolution, key, img, (self.sequence, i))
                for img in images for i in self.attacked_frames()}

    @property
    def gradients_per_key(self) -> int:
        """Surrogate gradients per bank entry: 1 for FGSM, ``steps`` for the iterative methods, times the EOT draws
        of an adaptive attack on a randomised defense."""
        from advslam.attacks.registry import get_method

        a = self.attack
        n = int(a.steps or 10) if get_method(a.method).iterative else 1
        defense = dict(self.slam).get("defense")
        if a.adaptive and defense and _randomized(defense):  # EOT: each gradient averages eot draws
            from advslam.defenses.adaptive import DEFAULT_EOT

            n *= a.eot or DEFAULT_EOT
        return n


def _surrogate_id(spec: str) -> str:
    """A surrogate as the bank names it: a known TFLite model the same whether named or given by its file path
    (``tflite:mobilenet_v2_1.0_224_quant`` and ``tflite:DIR/mobilenet_v2_1.0_224_quant.tflite`` share entries)."""
    from advslam.attacks.imagenet_models import known_model_name

    kind, _, arg = spec.partition(":")
    name = known_model_name(Path(arg).name) if kind == "tflite" else None
    return f"tflite:{name}" if name else spec


def _canonical(defense: str | None) -> str | None:
    from advslam.defenses import parse_defense

    pipeline = parse_defense(defense)
    return None if pipeline is None else pipeline.spec


def _randomized(defense: str) -> bool:
    from advslam.defenses import parse_defense

    pipeline = parse_defense(defense)
    return pipeline is not None and pipeline.randomized


@dataclass
class JobPlan:
    """A job's runs and the extra surrogate work outside runs (a notebook's figures)."""

    name: str
    notebook: str
    runs: list[PlannedRun] = field(default_factory=list)
    #: (surrogate, resolution) -> frames: gradients the notebook takes outside any run (its figures)
    extra_gradients: dict[tuple[str, str], int] = field(default_factory=dict)
    #: (features,) -> images the notebook runs through a front end outside any run
    extra_features: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


# ---- parameters ------------------------------------------------------------------------------------------------

def job_parameters(notebook: Path, parameters: dict) -> dict[str, Any]:
    """The notebook's declared defaults (its parameters cell) overridden by the job's parameters."""
    from advslam.batch.params import notebook_parameters

    out: dict[str, Any] = {}
    for name, declared in notebook_parameters(Path(notebook)).items():
        try:
            out[name] = ast.literal_eval(str(declared.get("default")))
        except (ValueError, SyntaxError):
            out[name] = declared.get("default")
    out.update(parameters)
    return out


def sequence_length(spec: str, frames: int | None, start: int = 0, data_dir: str | Path = "data") -> tuple[int, str]:
    """(frames a run of ``spec`` tracks, a note when that length is assumed because the sequence is absent)."""
    from advslam.data.tum import TumSequence
    from advslam.errors import DataError
    from advslam.study.notebook import resolve_sequence

    if spec == "synthetic":
        return int(frames or 300), ""
    try:
        n = len(TumSequence(resolve_sequence(spec, frames, data_dir), start=start, max_frames=frames))
        return n, ""
    except DataError:
        n = int(frames) if frames else UNKNOWN_LENGTH
        return n, "" if frames else f"{spec} is not on disk: its length is assumed to be {UNKNOWN_LENGTH} frames"


# ---- the planners: one per notebook ---------------------------------------------------------------------------

#: A planner adds a job's runs (and notes) to its plan from the job's parameters; ``data_dir`` finds sequences.
Planner = Callable[[dict, JobPlan, str], None]
PLANNERS: dict[str, Planner] = {}


def planner(notebook: str):
    def register(fn: Planner) -> Planner:
        PLANNERS[notebook] = fn
        return fn
    return register


def _length(p: dict, plan: JobPlan, data_dir: str, start: int = 0) -> int:
    """The frames the job's runs track (``p``'s sequence and frames), its assumption noted in the plan."""
    n, note = sequence_length(p["sequence"], p.get("frames"), start, data_dir)
    if note and note not in plan.notes:
        plan.notes.append(note)
    return n


def _grid_runs(p: dict, grid: dict[str, AttackConfig], plan: JobPlan, data_dir: str, features: str | None = None,
               slam: tuple = ()) -> None:
    n = _length(p, plan, data_dir)
    plan.runs += [PlannedRun("grid", p["sequence"], features or p["features"], n, 0, a, slam) for a in grid.values()]


def _surrogate(p: dict) -> str:
    return resolve_surrogate(p.get("surrogate", "default"))


#: The notebooks that run one grid of :mod:`advslam.study.grids` on their sequence, and a note where it bounds.
_ONE_GRID: dict[str, tuple[Callable[[dict], dict], str | None]] = {
    "00_quickstart": (lambda p: grids.quickstart(_surrogate(p), p["eps"], p["resolution"]), None),
    "03_rate": (lambda p: grids.rate(_surrogate(p), p["eps"], p["rates"], p["noise_seeds"], p["resolution"]), None),
    "05_spatial": (lambda p: grids.spatial(_surrogate(p), p["eps"], p["detector"], p["noise_seeds"], p["resolution"]),
                   "Spatially-Adaptive: every frame counted as holding a box (an upper bound)"),
    "07_targeted": (lambda p: grids.targeted(_surrogate(p), p["eps_list"], p["steps"], p["target_seeds"],
                                             p["noise_seeds"], p["resolution"]), None),
    "08_depth": (lambda p: grids.depth(_surrogate(p), p["eps"], p["modalities"], p["depth_sigmas"], p["noise_seeds"],
                                       p["resolution"]), None),
}


def _one_grid(notebook: str) -> Planner:
    grid, note = _ONE_GRID[notebook]

    def plan_grid(p: dict, plan: JobPlan, data_dir: str) -> None:
        _grid_runs(p, grid(p), plan, data_dir)
        plan.notes += [note] if note else []
    return plan_grid


for _notebook in _ONE_GRID:
    planner(_notebook)(_one_grid(_notebook))


@planner("01_perturbations")
def _perturbations(p: dict, plan: JobPlan, data_dir: str) -> None:
    plan.extra_gradients[(_surrogate(p), p["resolution"])] = 1  # one frame's sign serves every eps shown


@planner("02_all_frames")
def _all_frames(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.slam.config import SlamConfig

    for profile in p["profiles"]:
        slam = () if profile == SlamConfig().profile else (("profile", profile),)
        _grid_runs(p, grids.all_frames(_surrogate(p), p["eps_list"], p["noise_seeds"], p["random_eps"],
                                       p["resolution"]), plan, data_dir, slam=slam)
    for s in p["ransac_seeds"]:  # Study.clean_spread: the default seed is the grid's own baseline
        slam = () if s == SlamConfig().seed else (("seed", int(s)),)
        _grid_runs(p, {"clean": AttackConfig()}, plan, data_dir, slam=slam)


@planner("04_time_adaptive")
def _time_adaptive(p: dict, plan: JobPlan, data_dir: str) -> None:
    s = _surrogate(p)
    _grid_runs(p, grids.time_adaptive(s, p["eps"], p["signal"], p["window"], p["noise_seeds"], p["resolution"]),
               plan, data_dir)
    # The control's count is the time-adaptive run's attacked share, known only after it: at most every frame.
    _grid_runs(p, grids.time_controls(s, p["eps"], _length(p, plan, data_dir), p["noise_seeds"], p["resolution"]),
               plan, data_dir)
    plan.notes.append("Time-Adaptive: every frame counted as attacked (an upper bound)")


@planner("06_features")
def _features(p: dict, plan: JobPlan, data_dir: str) -> None:
    n = int(p["n_stats_frames"]) + 1  # the statistics' frames and the pictured one
    plan.extra_gradients[(_surrogate(p), p["resolution"])] = n
    plan.extra_features[p["features"]] = 3 * n  # clean, FGSM and noise images


@planner("09_transferability")
def _transferability(p: dict, plan: JobPlan, data_dir: str) -> None:
    for fe in p["front_ends"]:
        _grid_runs(p, grids.transfer(p["surrogates"], p["eps"], p["noise_seeds"], p["resolution"]), plan, data_dir,
                   features=fe)


@planner("10_breakpoints")
def _breakpoints(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.study import breakpoints as bp

    n = _length(p, plan, data_dir, p["start"])
    evals = bp.max_evaluations(p["rel_tol"])
    for profile in p["profiles"]:
        for fe in p["front_ends"]:
            factories = bp.attack_factories(fe, p["steps"], p["transfer"])
            for s in p["seeds"]:
                slam = (("profile", profile), ("seed", int(s)))
                plan.runs.append(PlannedRun("breakpoints", p["sequence"], fe, n, p["start"], AttackConfig(), slam))
                for name in p["attacks"]:
                    if name not in factories:
                        continue
                    # The budgets the search visits are known only as it goes; distinct ones stand in for them.
                    plan.runs += [PlannedRun("breakpoints", p["sequence"], fe, n, p["start"],
                                             factories[name](bp.EPS_MAX / (k + 1), s), slam) for k in range(evals)]
    plan.notes.append(f"break points: every search counted at its most runs ({evals} budgets; two when the "
                      "largest budget does not break tracking or the smallest does)")


@planner("11_whitebox_transfer")
def _whitebox(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.study import whitebox

    n = _length(p, plan, data_dir, p["start"])
    rungs = whitebox.select_ladder(p["ladder"])
    for s in p["seeds"]:
        slam = (("profile", p["profile"]), ("seed", int(s)))
        for _, cfg in whitebox.attacks(eps=p["eps"], steps=p["steps"], seed=s, front_end=p["front_end"],
                                       ladder=rungs).values():
            plan.runs.append(PlannedRun("whitebox", p["sequence"], p["front_end"], n, p["start"], cfg, slam))


def plan_job(name: str, notebook: Path, parameters: dict, data_dir: str | Path = "data") -> JobPlan:
    """The runs one job of a parameter file needs."""
    stem = Path(notebook).stem
    if stem not in PLANNERS:
        raise ConfigError(f"job {name}: notebook {stem} has no planner in advslam.batch.plan (known: "
                        f"{', '.join(sorted(PLANNERS))}); register one with @planner({stem!r})")
    plan = JobPlan(name, stem)
    try:
        PLANNERS[stem](job_parameters(Path(notebook), parameters), plan, str(data_dir))
    except KeyError as exc:
        raise ConfigError(f"job {name}: notebook {stem} declares no parameter {exc} that its planner reads") from None
    return plan


def unique(runs: Iterable[PlannedRun]) -> list[PlannedRun]:
    """The runs once each, as the run cache runs them (first occurrence kept)."""
    return list(dict.fromkeys(runs))


def gradient_count(runs: Iterable[PlannedRun]) -> int:
    """Surrogate gradients the runs need between them, each bank entry once."""
    seen: dict[tuple, int] = {}
    for r in runs:
        for k in r.gradient_keys():
            seen.setdefault(k, r.gradients_per_key)
    return sum(seen.values())


@planner("12_defenses")
def _defenses(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.study import defended

    n = _length(p, plan, data_dir, p["start"])
    for spec in defended.check(p["defenses"], p["seeds"], n):
        for s in p["seeds"]:
            slam = (("profile", p["profile"]), ("seed", int(s)), *((("defense", spec),) if spec != defended.NONE else ()))
            for cfg in defended.attackers(eps=p["eps"], steps=p["steps"], seed=s, front_end=p["front_end"],
                                          defended=spec != defended.NONE, eot=p["eot"]).values():
                plan.runs.append(PlannedRun("defenses", p["sequence"], p["front_end"], n, p["start"], cfg, slam))


@planner("13_blackbox")
def _blackbox(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.study import blackbox

    n = _length(p, plan, data_dir, p["start"])
    for s in p["seeds"]:
        slam = (("profile", p["profile"]), ("seed", int(s)))
        for target in p["targets"] if p["sources"] else ():
            for _, _, cfg in blackbox.transfer_attacks(sources=p["sources"], target=target, eps=p["eps"],
                                                       steps=p["steps"], seed=s).values():
                plan.runs.append(PlannedRun("blackbox", p["sequence"], target, n, p["start"], cfg, slam))
        # A delta's file is named by what it is learned from, known once learned: a name per source and seed here.
        files = {src: f"<universal {src} seed {s}>" for src in p["universal_sources"]}
        family = blackbox.universal_dirname(p["universal_train"], train_frames=p["universal_frames"],
                                            stride=p["universal_stride"], steps=p["universal_steps"],
                                            batch=p["universal_batch"], profile=p["profile"], frames=n,
                                            start=p["start"])
        for target in p["universal_targets"] if files else ():
            for _, _, cfg in blackbox.universal_attacks(files, f"<fixed noise seed {s}>", target=target, eps=p["eps"],
                                                        seed=s).values():
                plan.runs.append(PlannedRun(family, p["sequence"], target, n, p["start"], cfg, slam))
        for target in p["query_targets"]:
            for _, _, cfg in blackbox.query_attacks(target=target, eps=p["eps"], queries=p["queries"], seed=s).values():
                plan.runs.append(PlannedRun("query", p["sequence"], target, n, p["start"], cfg, slam))
    if p["query_targets"]:
        plan.notes.append(f"query attack: each attacked frame's {p['queries']} probes of the SLAM are not priced "
                          "(each about one clean frame's front end and tracking)")
    for src in p["universal_sources"]:
        key = (blackbox.source_spec(src), "native")
        plan.extra_gradients[key] = plan.extra_gradients.get(key, 0) + \
            len(p["seeds"]) * p["universal_steps"] * min(p["universal_batch"], p["universal_frames"])


@planner("14_margin")
def _margin(p: dict, plan: JobPlan, data_dir: str) -> None:
    from advslam.study import margin

    grid = margin.settings(p["profiles"], p["top_ks"], p["relocalization_off"])
    for name, slam in grid.items():
        for start in p["starts"]:
            n = _length(p, plan, data_dir, start)
            for s in p["seeds"]:
                pairs = tuple(sorted({**slam, "seed": int(s)}.items()))
                for cfg in margin.attacks(eps=p["eps"], seed=s).values():
                    plan.runs.append(PlannedRun(f"margin {name}", p["sequence"], p["features"], n, start, cfg, pairs))
