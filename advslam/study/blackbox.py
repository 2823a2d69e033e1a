"""Black-box attacks that might break a CNN SLAM (issue 31 §3): feature-network transfer and universal perturbations.

The black-box rule: no gradient and no weights of the *target* front end. Threat models:

- **feature-network transfer** (:func:`compare_transfer`): PGD with random start on another learned front end's
  match loss (``feature:SOURCE:match``; an ensemble ``A+B`` averages the members' losses), the perturbation added
  to the frames the target front end sees. A source equal to the target is the white box (the upper bound); ORB
  has no network and is a target only. The perturbation of a frame depends on the source, the frame and the seed,
  never on the target, so the bank computes it once for every target.
- **universal perturbation** (:func:`compare_universal`): one delta learned on frames of *another* sequence
  (:mod:`advslam.attacks.universal`) and added unchanged to every judged frame: the attack a poster or a
  projector could carry. Learned on the target's own network it is the physical attacker's upper bound; on another
  network, a black box. Its control besides luma-matched noise: a *fixed* random sign pattern of the same budget,
  shared by R, G, B (the same pattern every frame, as the universal delta is).

- **query attack** (:func:`compare_query`): Square Attack on what the SLAM publishes per frame (its tracking state
  and the number of map points it tracked), ``queries`` probes a frame (:mod:`advslam.attacks.query`): no network
  of the attacker's at all.

Every attack is paired per seed with the luma-matched noise control of the same budget and the clean run, on the
same target, profile and frames; :func:`summarize` (one row per target and attack) is
:func:`advslam.study.whitebox.summarize` per target: the verdict of median inliers against the control by the one
rule (:func:`advslam.report.stats.compare`) with its minimum detectable effect.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from advslam.attacks.config import AttackConfig
from advslam.errors import AttackError, ConfigError

logger = logging.getLogger(__name__)

CLEAN, CONTROL = "clean", "noise (luma-matched)"
FIXED_NOISE = "fixed noise pattern"
#: Front ends with a network (a source or a white box); ORB is a target only.
SOURCES = ("xfeat", "aliked", "disk")


def source_spec(source: str) -> str:
    """The surrogate spec of a source: ``NAME`` -> ``feature:NAME:match``; ``A+B`` -> their ensemble."""
    parts = source.split("+")
    bad = [p for p in parts if p not in SOURCES]
    if bad or not source:
        raise ConfigError(f"unknown source {source!r}: name one of {list(SOURCES)} or an ensemble 'A+B' of them")
    specs = [f"feature:{p}:match" for p in parts]
    return specs[0] if len(specs) == 1 else "ensemble:" + "+".join(specs)


def is_white_box(source: str, target: str) -> bool:
    """Whether an attack from ``source`` uses the target's own network (alone or as an ensemble member)."""
    return target in source.split("+")


def _kind(source: str, target: str) -> str:
    return "white box" if is_white_box(source, target) else "transfer"


def check(seeds: Sequence[int], frames: int, targets: Sequence[str]) -> None:
    from advslam.slam.features import EXTRACTORS

    if not list(seeds):
        raise ConfigError("seeds=[]: give at least one seed (five or more for a finding)")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ConfigError(f"frames={frames!r}: need a whole number >= 2 (tracking starts on the second frame)")
    bad = [t for t in targets if t not in EXTRACTORS]
    if bad:
        raise ConfigError(f"unknown target front end(s) {bad}; choose from {list(EXTRACTORS)}")


def transfer_attacks(*, sources: Sequence[str], target: str, eps: float, steps: int, seed: int) -> dict:
    """Attack name -> (kind, source, AttackConfig) on one target for one seed: clean, the control, each source."""
    out = {CLEAN: ("clean", "", AttackConfig()),
           CONTROL: ("control", "", AttackConfig(method="noise", channels="shared", eps=eps, seed=seed))}
    for src in sources:
        out[f"pgd {src}"] = (_kind(src, target), src, AttackConfig(method="pgd", surrogate=source_spec(src), eps=eps,
                                                                   steps=steps, random_start=True, seed=seed))
    return out


def _rows(seq_dir, attacks: dict, *, target: str, profile: str, frames: int, start: int, seed: int, base: Path,
          device: str) -> list[dict]:
    from advslam.study.breakpoints import frame_stats
    from advslam.study.experiment import run_experiment
    from advslam.study.notebook import run_provenance, sequence_name, surrogate_name
    from advslam.study.whitebox import run_dirname

    rows = []
    for name, (kind, source, cfg) in attacks.items():
        res = run_experiment(seq_dir, cfg, base / target / run_dirname(name) / f"seed{seed}", features=target,
                             max_frames=frames, start=start, slam_overrides={"profile": profile, "seed": seed},
                             progress=False, device=device)
        fs = frame_stats(res.out_dir / "frames.csv")
        summary = res.run.get("summary", {})
        rows.append({"target": target, "attack": name, "kind": kind, "source": source, "method": cfg.method,
                     "surrogate": surrogate_name(cfg.surrogate), "eps": 0.0 if cfg.method == "none" else cfg.eps,
                     "seed": seed, "median_inliers": fs.median_inliers, "lost_pct": 100 * fs.lost_fraction,
                     "ate_rmse": res.metrics.get("ate_rmse_se3_m"), "ssim": summary.get("mean_ssim"),
                     # the columns study.glue_runs glues and the run's provenance
                     "run": f"{target} {name}", "sequence": sequence_name(str(seq_dir)), "features": target,
                     "profile": profile,
                     **{k: res.metrics.get(k) for k in ("ate_mean_origin_m", "ate_rmse_se3_m", "untracked_pct")},
                     "attacked_frac": summary.get("attacked_frac"), "gradients": summary.get("gradients"),
                     "cached": res.cached, **run_provenance(res), "out_dir": str(res.out_dir)})
    return rows


def compare_transfer(seq_dir: str | Path, *, sources: Sequence[str] = ("aliked", "disk", "aliked+disk", "xfeat"),
                     targets: Sequence[str] = ("xfeat", "aliked", "disk", "orb"), eps: float = 0.03, steps: int = 10,
                     frames: int = 30, start: int = 0, seeds: Sequence[int] = (0, 1, 2, 3, 4),
                     profile: str = "orbslam2", runs_dir: str | Path = "reports/runs", device: str = "cpu"
                     ) -> pd.DataFrame:
    """The source x target matrix: one row per (target, attack, seed); see the module docstring."""
    seeds = list(seeds)
    check(seeds, frames, targets)
    for src in sources:
        source_spec(src)
    base = Path(runs_dir) / Path(seq_dir).name / f"transfer-{profile}-n{frames}-s{start}"
    rows = []
    for target in targets:
        for s in seeds:
            rows += _rows(seq_dir, transfer_attacks(sources=sources, target=target, eps=eps, steps=steps, seed=s),
                          target=target, profile=profile, frames=frames, start=start, seed=s, base=base, device=device)
    return pd.DataFrame(rows)


def training_frames(seq_dir: str | Path, frames: int, stride: int) -> list[np.ndarray]:
    """Every ``stride``-th RGB frame of a sequence, ``frames`` of them from its start: what a universal delta is
    learned on (spread over the sequence, so it sees the scene from many poses)."""
    from advslam.data.tum import TumSequence

    seq = TumSequence(seq_dir)
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ConfigError(f"stride={stride!r}: give a whole number of frames >= 1")
    idx = list(range(0, len(seq), stride))[:frames]
    if len(idx) < frames:
        raise ConfigError(f"{seq_dir}: {len(seq)} frames hold only {len(idx)} at stride {stride}; asked for {frames}")
    return [seq[i].rgb for i in idx]


def universal_file(train_dir: str | Path, source: str, *, eps: float, steps: int, batch: int, frames: int,
                   stride: int, seed: int, cache: str | Path, device: str = "cpu") -> Path:
    """The universal delta of ``source`` learned on ``train_dir`` (learned now unless a file for exactly these
    inputs exists): named by the training frames' content, the surrogate's key, the settings and the code version,
    so a rerun reads it back and any change learns anew; written atomically."""
    from advslam.attacks import universal
    from advslam.attacks.surrogates import check_device, load_surrogate
    from advslam.core.provenance import frame_sha256, sha256_json
    from advslam.core.runkey import code_version

    from advslam.attacks.feature_surrogate import _weights_path
    from advslam.core.runkey import file_sha256

    imgs = training_frames(train_dir, frames, stride)
    spec = source_spec(source)
    key = sha256_json({"frames": [frame_sha256(im) for im in imgs], "spec": spec, "eps": eps, "steps": steps,
                       "batch": batch, "seed": seed, "code": code_version(), "version": universal.UNIVERSAL_VERSION,
                       "weights": [file_sha256(_weights_path(p)) for p in source.split("+")]})
    path = Path(cache) / f"universal-{source.replace('+', '_')}-{key[:16]}.npz"
    if path.is_file():
        try:
            universal.load(path)
        except AttackError as exc:  # a damaged file: learned again, never used
            logger.warning("%s; learning it again", exc)
            path.unlink()
    if not path.is_file():
        dev = check_device(device)
        sur = load_surrogate(spec, device=dev)
        u = universal.learn(imgs, sur, eps, steps=steps, batch=batch, seed=seed, device=dev)
        universal.save(u, path, train_sequence=Path(train_dir).name, train_stride=stride, key=key)
    return path


def fixed_noise_file(shape: tuple[int, int, int], eps: float, seed: int, cache: str | Path) -> Path:
    """A fixed random sign pattern (shared by R, G, B) at ``eps``, stored as a universal delta: the control that,
    like the universal delta, is the same on every frame."""
    from advslam.attacks import universal
    from advslam.attacks.noise import sign_noise

    tag = hashlib.sha256(f"{shape}-{eps!r}-{seed}-v{universal.UNIVERSAL_VERSION}".encode()).hexdigest()[:16]
    path = Path(cache) / f"fixed-noise-{tag}.npz"
    if not path.is_file():
        delta = sign_noise(shape[0], shape[1], eps, seed=seed, channels="shared")
        universal.save(universal.Universal(delta, eps, {"version": universal.UNIVERSAL_VERSION, "surrogate": None,
                                                        "eps": eps, "seed": seed}), path, kind="fixed noise")
    return path


def universal_dirname(train: str, *, train_frames: int, stride: int, steps: int, batch: int, profile: str,
                      frames: int, start: int) -> str:
    """The directory of one universal study's runs: what its deltas are learned from and how, and the judged
    window (two jobs that learn differently never share, or overwrite, each other's runs)."""
    return f"universal-from-{train}-f{train_frames}x{stride}-k{steps}b{batch}-{profile}-n{frames}-s{start}"


def _check_disjoint(train_dir, train_frames: int, stride: int, seq_dir, frames: int, start: int) -> None:
    """A ConfigError when a training frame is one of the judged frames (by content: a head of a sequence and the
    sequence itself are different directories holding the same images)."""
    from advslam.core.provenance import frame_sha256
    from advslam.data.tum import TumSequence

    train = {frame_sha256(im) for im in training_frames(train_dir, train_frames, stride)}
    judged = TumSequence(seq_dir, start=start, max_frames=frames)
    shared = [f.index for f in judged if frame_sha256(f.rgb) in train]
    if shared:
        raise ConfigError(f"the universal delta would be judged on frames it was learned on ({seq_dir}, frames "
                          f"{shared[:5]}{' ...' if len(shared) > 5 else ''}): learn it on another sequence")


def compare_universal(seq_dir: str | Path, train_dir: str | Path, *, sources: Sequence[str] = ("xfeat", "aliked"),
                      targets: Sequence[str] = ("xfeat", "orb"), eps: float = 0.03, steps: int = 40, batch: int = 4,
                      train_frames: int = 20, train_stride: int = 7, frames: int = 30, start: int = 0,
                      seeds: Sequence[int] = (0, 1, 2, 3, 4), profile: str = "orbslam2",
                      runs_dir: str | Path = "reports/runs", device: str = "cpu") -> pd.DataFrame:
    """Each source's universal delta (one per seed), learned on ``train_dir`` and judged on ``seq_dir``'s frames
    by every target, beside the clean run, the luma-matched noise control and a fixed random pattern; one row per
    (target, attack, seed)."""
    from advslam.data.tum import TumSequence

    seeds = list(seeds)
    check(seeds, frames, targets)
    if Path(train_dir).resolve() == Path(seq_dir).resolve():
        raise ConfigError(f"the universal delta is learned on {train_dir} and judged on the same sequence: judge it "
                          "on another sequence (the attacker has not seen the attacked frames)")
    _check_disjoint(train_dir, train_frames, train_stride, seq_dir, frames, start)
    base = Path(runs_dir) / Path(seq_dir).name / universal_dirname(Path(train_dir).name, train_frames=train_frames,
                                                                   stride=train_stride, steps=steps, batch=batch,
                                                                   profile=profile, frames=frames, start=start)
    cache = base / "deltas"
    shape = TumSequence(seq_dir)[start].rgb.shape
    rows = []
    for s in seeds:
        files = {src: universal_file(train_dir, src, eps=eps, steps=steps, batch=batch, frames=train_frames,
                                     stride=train_stride, seed=s, cache=cache, device=device) for src in sources}
        fixed = fixed_noise_file(shape, eps, s, cache)
        for target in targets:
            rows += _rows(seq_dir, universal_attacks(files, fixed, target=target, eps=eps, seed=s), target=target,
                          profile=profile, frames=frames, start=start, seed=s, base=base, device=device)
    return pd.DataFrame(rows)


def universal_attacks(files: dict, fixed: str | Path, *, target: str, eps: float, seed: int) -> dict:
    """Attack name -> (kind, source, AttackConfig) on one target for one seed: clean, the two controls (luma-matched
    noise drawn per frame, the fixed pattern ``fixed``) and each source's delta (``files``: source -> path)."""
    out = {CLEAN: ("clean", "", AttackConfig()),
           CONTROL: ("control", "", AttackConfig(method="noise", channels="shared", eps=eps, seed=seed)),
           FIXED_NOISE: ("control", "", AttackConfig(method="universal", perturbation=str(fixed), eps=eps, seed=seed))}
    for src, f in files.items():
        out[f"universal {src}"] = (_kind(src, target), src,
                                   AttackConfig(method="universal", perturbation=str(f), eps=eps, seed=seed))
    return out


def query_attacks(*, target: str, eps: float, queries: int, seed: int) -> dict:
    """Attack name -> (kind, source, AttackConfig) of the query study on one target for one seed: clean, the
    luma-matched control and the Square Attack on what the SLAM publishes (its source: the SLAM itself)."""
    return {CLEAN: ("clean", "", AttackConfig()),
            CONTROL: ("control", "", AttackConfig(method="noise", channels="shared", eps=eps, seed=seed)),
            f"square q{queries}": ("query", "", AttackConfig(method="square", eps=eps, queries=queries, seed=seed))}


def compare_query(seq_dir: str | Path, *, targets: Sequence[str] = ("xfeat",), eps: float = 0.03, queries: int = 20,
                  frames: int = 30, start: int = 0, seeds: Sequence[int] = (0, 1, 2, 3, 4), profile: str = "orbslam2",
                  runs_dir: str | Path = "reports/runs", device: str = "cpu") -> pd.DataFrame:
    """The Square Attack on each target's published tracking state and tracked map points (``queries`` probes a
    frame, :mod:`advslam.attacks.query`), beside the clean run and the luma-matched control; one row per (target,
    attack, seed)."""
    seeds = list(seeds)
    check(seeds, frames, targets)
    base = Path(runs_dir) / Path(seq_dir).name / f"query-{profile}-n{frames}-s{start}"
    rows = []
    for target in targets:
        for s in seeds:
            rows += _rows(seq_dir, query_attacks(target=target, eps=eps, queries=queries, seed=s), target=target,
                          profile=profile, frames=frames, start=start, seed=s, base=base, device=device)
    return pd.DataFrame(rows)


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (target, attack): :func:`advslam.study.whitebox.summarize` of each target's rows (ratio of median
    inliers to the luma-matched control's, LOST %, verdict with its MDE), with the target and source."""
    from advslam.study import whitebox

    if "target" not in df.columns:
        raise ConfigError("summarize: the table lacks the column 'target'; pass compare_transfer()'s or "
                          "compare_universal()'s table")
    from advslam.report.stats import compare

    out = []
    for target, g in df.groupby("target", sort=False):
        s = whitebox.summarize(g)
        src = g.drop_duplicates("attack").set_index("attack")["source"]
        s.insert(0, "target", target)
        s.insert(2, "source", s["attack"].map(src))
        fixed = g[g["attack"] == FIXED_NOISE]["median_inliers"].astype(float).tolist()
        if fixed:  # a universal delta is also read against the pattern that, like it, never changes
            verdicts = {name: compare(h["median_inliers"].astype(float).tolist(), fixed)
                        for name, h in g[g["kind"].isin(["white box", "transfer", "query"])].groupby("attack")}
            s["verdict_fixed"] = s["attack"].map(lambda a: verdicts[a].verdict if a in verdicts else None)
            s["mde_fixed_inliers"] = s["attack"].map(lambda a: verdicts[a].mde if a in verdicts else None)
        out.append(s)
    return pd.concat(out, ignore_index=True)


def matrix(summary: pd.DataFrame, value: str = "lost_pct_mean") -> pd.DataFrame:
    """Source x target table of ``value`` (the attacks with a source: transfer and white box)."""
    s = summary[summary["source"].fillna("") != ""]
    return s.pivot_table(index="source", columns="target", values=value, aggfunc="first", sort=False)


_WORDS = {"smaller": "fewer inliers than noise", "larger": "more inliers than noise",
          "no effect": "no effect beyond noise"}


def sentences(summary: pd.DataFrame, where: str) -> list[str]:
    """One sentence per (target, attack with a source): its kind, LOST % with CI, the ratio of median inliers to the
    control's, the verdict against the luma-matched control and, for "no effect", the smallest change it could
    have seen."""
    out = []
    for r in summary.itertuples():
        if r.kind not in ("white box", "transfer", "query"):
            continue
        many = r.seeds >= 2
        lost = f"{r.lost_pct_mean:.1f} % LOST" + (f" [{r.lost_pct_ci_low:.1f}, {r.lost_pct_ci_high:.1f}]" if many else "")
        ratio = f"median inliers {r.ratio_mean:.3g}" + (f" [{r.ratio_ci_low:.3g}, {r.ratio_ci_high:.3g}]" if many else "")
        if r.verdict == "no verdict":
            said = f"no verdict ({r.verdict_reason})"
        else:
            said = f"**{_WORDS[r.verdict]}**"
            if r.verdict == "no effect" and pd.notna(r.mde_inliers):
                said += f" (smallest change it could have seen ±{r.mde_inliers:.1f} inliers)"
        fixed = getattr(r, "verdict_fixed", None)
        if isinstance(fixed, str):
            said += f"; against the fixed random pattern: {_WORDS.get(fixed, fixed)}"
        model = {"white box": "white box", "query": "query black box"}.get(r.kind, "black box")
        out.append(f"{r.attack} → {r.target} ({model}), {where}: "
                   f"{lost}, {ratio} of the luma-matched control's, {r.seeds} seed{'s' if r.seeds != 1 else ''}: "
                   f"{said}")
    return out


def best_blackbox(summary: pd.DataFrame, target: str = "xfeat") -> dict | None:
    """The black-box attack (kind transfer) that left fewest median inliers on ``target``, as a dict of its row."""
    s = summary[(summary["target"] == target) & (summary["kind"] == "transfer")]
    if s.empty:
        return None
    return s.sort_values("ratio_mean", kind="stable").iloc[0].to_dict()
