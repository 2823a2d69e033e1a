"""The attacked run: clean frames -> schedule -> perturbation (bank) -> SLAM, online, frame by frame.

One :class:`AttackConfig` describes one experiment of the study (method, budget, surrogate, schedule,
modality). :func:`run_experiment` writes, into ``out_dir``:

- the SLAM outputs (``trajectory.txt``, ``frames.csv``, ``metrics.json``);
- ``attack.csv``: per frame, attacked or not, fraction of pixels attacked, L-inf, L2, PSNR vs clean and the
  grey-level change feature detectors see;
- ``run.json``: every parameter, the parameter hash, summary numbers and provenance.

A run whose ``run.json`` exists with the same parameter hash is returned as is, not redone. A run writes into
a temporary sibling directory renamed into place at the end, so an interrupted run leaves no partial outputs.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from advslam.data.tum import Frame, TumSequence
from advslam.errors import ConfigError
from advslam.provenance import atomic_write_json, provenance, sequence_checksum, sha256_json, umask_mode

logger = logging.getLogger(__name__)

METHODS = ("none", "fgsm", "pgd", "mifgsm", "difgsm", "noise")
MODALITIES = ("rgb", "depth", "rgbd")
#: Bumped when the meaning of a run's outputs changes, so old cached runs are not reused.
RUN_VERSION = 1
OUTPUTS = ("trajectory.txt", "frames.csv", "metrics.json", "attack.csv", "run.json")


@dataclass(frozen=True)
class AttackConfig:
    """One attack of the study. ``method="none"`` is the clean baseline."""

    method: str = "none"
    surrogate: str | None = None
    eps: float = 0.05
    targeted: bool = False
    steps: int = 10
    alpha: float | None = None  #: PGD step; None = eps / 4
    random_start: bool = False
    seed: int = 0  #: noise seed (the control), PGD random start / target-label seed
    block: int = 1  #: noise control: constant over BxB blocks
    channels: str = "independent"  #: noise control: "independent" or "shared" across RGB
    resolution: str = "native"
    schedule: str = "all"
    rate: str | None = None
    phase: int = 0
    window: int | None = None
    signal: str = "work"
    detector: str | None = None
    modality: str = "rgb"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"unknown attack method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.modality not in MODALITIES:
            raise ConfigError(f"unknown modality {self.modality!r}; choose one of {', '.join(MODALITIES)}")
        if self.method not in ("none", "noise") and not self.surrogate:
            raise ConfigError(f"method {self.method!r} needs a surrogate spec (e.g. tflite:PATH)")
        if self.schedule == "spatial" and not self.detector:
            raise ConfigError("the spatial schedule needs a detector spec (darknet:CFG:WEIGHTS, onnx:PATH, oracle)")
        if self.method != "none":
            from advslam.attacks.base import check_eps

            check_eps(self.eps)

    @property
    def label(self) -> str:
        """A short human-readable name for tables and directory names."""
        if self.method == "none":
            return "baseline"
        parts = [self.method, f"eps{self.eps:g}", self.schedule]
        if self.schedule == "rate":
            parts.append(str(self.rate).replace("/", "of"))
        if self.modality != "rgb":
            parts.append(self.modality)
        if self.targeted:
            parts.append("targeted")
        if self.method == "noise":
            parts.append(f"seed{self.seed}")
        return "_".join(parts)


@dataclass
class RunResult:
    out_dir: Path
    metrics: dict
    run: dict
    cached: bool = False
    attack_rows: list[dict] = field(default_factory=list)


def run_params(seq: TumSequence, attack: AttackConfig, features: str, slam_overrides: dict | None) -> dict:
    """Everything that determines a run's outputs (hashed to decide whether a run can be reused)."""
    return {"version": RUN_VERSION, "sequence": seq.name, "sequence_sha256": sequence_checksum(seq.root),
            "n_frames": len(seq), "first_timestamp": float(seq.timestamps[0]) if len(seq) else None,
            "attack": dataclasses.asdict(attack), "features": features, "slam": slam_overrides or {}}


def _load_run(out_dir: Path, key: str) -> RunResult | None:
    run_json = out_dir / "run.json"
    if not run_json.is_file() or not all((out_dir / f).is_file() for f in OUTPUTS):
        return None
    run = json.loads(run_json.read_text())
    if run.get("params_sha256") != key:
        return None
    metrics = json.loads((out_dir / "metrics.json").read_text())
    return RunResult(out_dir, metrics, run, cached=True)


class _Perturber:
    """Turns a clean frame plus a schedule decision into the frame SLAM sees."""

    def __init__(self, attack: AttackConfig, device: str):
        self.attack = attack
        self.bank = None
        if attack.method != "noise":
            from advslam.attacks.bank import PerturbationBank
            from advslam.attacks.surrogates import load_surrogate

            sur = load_surrogate(attack.surrogate, resolution=attack.resolution, device=device)
            self.bank = PerturbationBank(sur, device=device)

    @property
    def gradients(self) -> int:
        """Gradient evaluations this run needed (0 when every perturbation came from the bank)."""
        return int(self.bank.stats["gradients"]) if self.bank is not None else 0

    def delta(self, image: np.ndarray, index: int) -> np.ndarray:
        """The perturbation (float32 HxWx3 in [-eps, eps]) for an 8-bit 3-channel image."""
        a = self.attack
        if a.method == "noise":
            from advslam.attacks.bank import frame_seed
            from advslam.attacks.noise import sign_noise

            # Seeded by run seed and frame index: independent per frame, reproducible per run.
            return sign_noise(image.shape[0], image.shape[1], a.eps, seed=frame_seed(a.seed, index),
                              block=a.block, channels=a.channels)
        kw: dict[str, Any] = {"frame_index": index, "seed": a.seed}
        if a.method in ("pgd", "mifgsm", "difgsm"):
            kw.update(steps=a.steps, alpha=a.alpha if a.alpha is not None else a.eps / 4,
                      targeted=a.targeted, random_start=a.random_start,
                      target_seed=a.seed if a.targeted else None)
        return self.bank.perturbation(image, a.method, a.eps, **kw)

    def __call__(self, frame: Frame, mask: np.ndarray | None) -> tuple[Frame, dict]:
        from advslam.attacks.apply import apply_perturbation, perturbation_stats

        a = self.attack
        rgb, depth = frame.rgb, frame.depth
        stats: dict[str, Any] = {}
        if a.modality in ("rgb", "rgbd"):
            delta = self.delta(frame.rgb, frame.index)
            rgb = apply_perturbation(frame.rgb, delta, mask)
            stats.update(image_distance(frame.rgb, rgb))
            ps = perturbation_stats(delta, a.eps)
            stats["grey_rel_eps"] = ps["grey_rel_eps"]
            stats["channel_sign_agreement"] = ps["channel_sign_agreement"]
        if a.modality in ("depth", "rgbd"):
            from advslam.attacks.depth import attack_depth

            depth, dstats = attack_depth(frame.depth, lambda img: self.delta(img, frame.index), a.eps, mask)
            stats.update({f"depth_{k}": v for k, v in dstats.items()})
        return frame.replace(rgb=rgb, depth=depth), stats


def image_distance(clean: np.ndarray, adv: np.ndarray) -> dict:
    """L-inf, L2 (image units in [0, 1]) and PSNR (dB) of the frame SLAM sees against the clean one."""
    d = adv.astype(np.float64) / 255.0 - clean.astype(np.float64) / 255.0
    mse = float(np.mean(d * d))
    return {"linf": float(np.abs(d).max()), "l2": float(np.sqrt(np.sum(d * d))),
            "psnr_db": float(10 * np.log10(1.0 / mse)) if mse > 0 else float("inf")}


def run_experiment(seq_dir: str | Path, attack: AttackConfig, out_dir: str | Path, *, features: str = "xfeat",
                   max_frames: int | None = None, start: int = 0, slam_overrides: dict | None = None,
                   save_frames: bool = False, device: str = "cpu", progress: bool = True,
                   force: bool = False) -> RunResult:
    """Run one experiment (or return the finished run with the same parameters)."""
    from advslam.attacks.schedules import make_schedule
    from advslam.slam.pipeline import SlamConfig, run_slam

    out_dir = Path(out_dir)
    seq = TumSequence(seq_dir, start=start, max_frames=max_frames)
    params = run_params(seq, attack, features, slam_overrides)
    key = sha256_json(params)
    if not force:
        done = _load_run(out_dir, key)
        if done is not None:
            logger.info("%s: finished run with the same parameters found, not redone", out_dir)
            return done

    detector = None
    if attack.schedule == "spatial":
        from advslam.detect import load_detector

        detector = load_detector(attack.detector)
    schedule = make_schedule(attack.schedule, rate=attack.rate, phase=attack.phase, window=attack.window,
                             signal=attack.signal, detector=detector)
    perturb = _Perturber(attack, device) if attack.method != "none" else None

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.partial-"))
    umask_mode(tmp)
    attack_rows: list[dict] = []

    def frames() -> Iterator[Frame]:
        for frame in seq:
            decision = schedule.decide(frame.index, frame) if perturb else None
            row: dict[str, Any] = {"index": frame.index, "timestamp": f"{frame.timestamp:.6f}",
                                   "attacked": int(bool(decision and decision.attack))}
            if decision is not None and decision.attack:
                frame_in, stats = perturb(frame, decision.mask)
                row["frac_pixels"] = float(decision.mask.mean()) if decision.mask is not None else 1.0
                row.update(stats)
                if save_frames:
                    _save_frame(tmp / "frames", frame_in)
            else:
                frame_in = frame
                row["frac_pixels"] = 0.0
            attack_rows.append(row)
            yield frame_in

    def on_record(index: int, record) -> None:
        schedule.observe(index, record)

    try:
        cfg = SlamConfig(features=features, **(slam_overrides or {}))
        extra = {"attack": dataclasses.asdict(attack), "label": attack.label}
        result = run_slam(frames(), seq.camera, cfg, out_dir=tmp, gt_path=_gt(seq), progress=progress,
                          extra=extra, on_record=on_record)
        _write_attack_csv(tmp / "attack.csv", attack_rows)
        metrics = json.loads((tmp / "metrics.json").read_text())
        summary = summarize(attack_rows, result)
        summary["gradients"] = perturb.gradients if perturb else 0
        run = {"params": params, "params_sha256": key, "label": attack.label, "summary": summary,
               "attacked_frames": list(getattr(schedule, "attacked", [])),
               "provenance": provenance(params, {"sequence_sha256": params["sequence_sha256"]})}
        atomic_write_json(tmp / "run.json", run)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        logger.error("run failed; its partial log is kept in %s", tmp)
        raise
    return RunResult(out_dir, metrics, run, cached=False, attack_rows=attack_rows)


def _gt(seq: TumSequence) -> Path | None:
    return seq.groundtruth_path if seq.groundtruth_path.is_file() else None


def summarize(rows: list[dict], result) -> dict:
    """Per-run summary numbers: attacked fraction, mean perturbation statistics, median inliers."""
    attacked = [r for r in rows if r["attacked"]]
    out: dict[str, Any] = {"n_frames": len(rows), "n_attacked": len(attacked),
                           "attacked_frac": len(attacked) / len(rows) if rows else 0.0}
    for k in ("linf", "l2", "psnr_db", "grey_rel_eps", "channel_sign_agreement", "depth_linf_m"):
        vals = [r[k] for r in attacked if k in r and np.isfinite(r[k])]
        if vals:
            out[f"mean_{k}"] = float(np.mean(vals))
    inliers = [r.n_inliers for r in result.records]
    out["median_inliers"] = float(np.median(inliers)) if inliers else 0.0
    return out


def _write_attack_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _save_frame(root: Path, frame: Frame) -> None:
    import cv2

    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    name = f"{frame.timestamp:.6f}.png"
    cv2.imwrite(str(root / "rgb" / name), frame.rgb[:, :, ::-1])
    cv2.imwrite(str(root / "depth" / name), np.round(frame.depth * 5000).astype(np.uint16))
