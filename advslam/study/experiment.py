"""The attacked run: clean frames -> schedule -> perturbation (bank) -> SLAM, online, frame by frame.

One :class:`~advslam.attacks.config.AttackConfig` describes one experiment of the study (method, budget,
surrogate, schedule, modality). :func:`run_experiment` writes, into ``out_dir``:

- the SLAM outputs (``trajectory.txt``, ``frames.csv``, ``metrics.json``), recorded by :mod:`advslam.slam.run`;
- ``attack.csv``: per frame, attacked or not, fraction of pixels attacked, L-inf, L2, PSNR vs clean and the
  grey-level change feature detectors see;
- ``run.json``: every parameter, the run key, summary numbers and provenance.

A run whose ``run.json`` holds the same key (parameters, frame and model content, code version: see
:mod:`advslam.core.runkey`) is returned as is, not redone. A run is staged in a partial directory renamed into place
at the end (:mod:`advslam.core.rundir`), so an interrupted run leaves ``out_dir`` as it was.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from advslam.attacks.config import AttackConfig
from advslam.data.tum import Frame, TumSequence
from advslam.core.provenance import atomic_write_json, provenance, sha256_json
from advslam.core.rundir import check_output_dir, staged
from advslam.core.runkey import code_version, file_sha256, frames_sha256, spec_sha256
from advslam.errors import ConfigError
from advslam.slam import feature_cache

__all__ = ["AttackConfig", "RunResult", "run_experiment", "run_params", "summarize"]

logger = logging.getLogger(__name__)

OUTPUTS = ("trajectory.txt", "frames.csv", "metrics.json", "attack.csv", "run.json")
#: Everything a run directory may hold (``frames/`` with ``save_frames``): what may be replaced.
RUN_CONTENTS = (*OUTPUTS, "frames")


@dataclass
class RunResult:
    out_dir: Path
    metrics: dict
    run: dict
    cached: bool = False
    attack_rows: list[dict] = field(default_factory=list)


def run_params(seq: TumSequence, attack: AttackConfig, features: str, slam_overrides: dict | None) -> dict:
    """Everything that determines a run's outputs (hashed into the run key that decides reuse)."""
    if attack.perturbation and not Path(attack.perturbation).expanduser().is_file():
        raise ConfigError(f"perturbation file {attack.perturbation!r} not found; learn and save one first "
                          "(advslam.attacks.universal)")
    return {"code_version": code_version(), "sequence": seq.name, "frames_sha256": frames_sha256(seq),
            "n_frames": len(seq), "first_timestamp": float(seq.timestamps[0]) if len(seq) else None,
            "attack": dataclasses.asdict(attack), "surrogate_sha256": spec_sha256(attack.surrogate),
            "detector_sha256": spec_sha256(attack.detector), "features": features, "slam": slam_overrides or {},
            # a universal delta is named by its file: its content keys the run
            **({"perturbation_sha256": file_sha256(attack.perturbation)} if attack.perturbation else {})}


def _load_run(out_dir: Path, key: str) -> RunResult | None:
    """The finished run in ``out_dir`` if its key is ``key``; None when missing, different or unreadable."""
    if not all((out_dir / f).is_file() for f in OUTPUTS):
        return None
    try:
        run = json.loads((out_dir / "run.json").read_text())
        if run.get("params_sha256") != key:
            return None
        metrics = json.loads((out_dir / "metrics.json").read_text())
    except (OSError, ValueError, AttributeError) as exc:
        logger.warning("%s: unreadable finished run (%s); running it again", out_dir, exc)
        return None
    return RunResult(out_dir, metrics, run, cached=True)


def run_experiment(seq_dir: str | Path, attack: AttackConfig, out_dir: str | Path, *, features: str = "xfeat",
                   max_frames: int | None = None, start: int = 0, slam_overrides: dict | None = None,
                   save_frames: bool = False, device: str = "cpu", progress: bool = True,
                   force: bool = False, prefetch: bool | None = None) -> RunResult:
    """Run one experiment (or return the finished run with the same key). ``prefetch``: run the front end a
    frame ahead of the tracker (the same records, sooner); None: unless the schedule reacts to SLAM's records.

    Every option is checked before anything is written: a bad option leaves ``out_dir`` as it was.
    """
    from advslam.attacks.perturber import Perturber
    from advslam.attacks.schedules import make_schedule
    from advslam.slam.config import SlamConfig
    from advslam.slam.system import track
    from advslam.slam.run import FrameLog, slam_metrics, write_outputs

    out_dir = Path(out_dir)
    check_output_dir(out_dir, RUN_CONTENTS)
    cfg = SlamConfig(features=features, **(slam_overrides or {}))
    seq = TumSequence(seq_dir, start=start, max_frames=max_frames)
    params = run_params(seq, attack, features, slam_overrides)
    key = sha256_json(params)
    if not force:
        done = _load_run(out_dir, key)
        if done is not None:
            logger.info("%s: finished run with the same key found, not redone", out_dir)
            return done
    if attack.needs_surrogate:
        from advslam.attacks.surrogates import check_device

        device = str(check_device(device))  # before any output exists; "auto" resolved

    detector = None
    if attack.schedule in ("spatial", "spatial-random"):
        from advslam.detect import load_detector

        detector = load_detector(attack.detector)
    schedule = make_schedule(attack.schedule, n_frames=len(seq), **attack.schedule_options(),
                             **({"detector": detector} if detector is not None else {}))
    if prefetch and schedule.reacts:
        raise ConfigError(f"schedule {attack.schedule!r} reacts to each frame's record: it cannot run the front "
                          "end a frame ahead (prefetch)")
    perturb = Perturber(attack, device, defense=cfg.defense) if attack.method != "none" else None
    attack_rows: list[dict] = []

    with staged(out_dir, RUN_CONTENTS) as tmp:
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

        with FrameLog(tmp / "frames.csv") as log:
            def on_record(index: int, record) -> None:
                schedule.observe(index, record)
                log.write(record)

            source = frames()
            if progress:
                from tqdm import tqdm

                source = tqdm(source, total=len(seq), unit="frame", desc=f"{attack.label}[{features}]")
            # The front end runs a frame ahead unless the schedule reacts to the last record (Time-Adaptive):
            # the same records either way (the features are the same bits), sooner.
            # Recorded frames' features come from the feature cache, except where the schedule reacts to the
            # SLAM's per-frame time, which a cached frame would shorten.
            # The query attacker probes the SLAM as it stands after the previous frame: the source may not be
            # read a frame early.
            queries = perturb is not None and perturb._query is not None
            if queries and prefetch:
                raise ConfigError("the square query attack probes the SLAM after each frame: it cannot run the "
                                  "front end a frame ahead (prefetch)")
            result = track(source, seq.camera, cfg, on_record=on_record,
                           prefetch=not (schedule.reacts or queries) if prefetch is None else prefetch,
                           share_features=feature_cache.enabled() and not schedule.reacts,
                           on_start=(lambda slam: setattr(perturb, "probe", slam.probe)) if queries else None)
        metrics = slam_metrics(result, cfg, _gt(seq), seq.root)
        metrics.update(attack=dataclasses.asdict(attack), label=attack.label)
        result.metrics = metrics
        write_outputs(tmp, result, metrics)
        _write_attack_csv(tmp / "attack.csv", attack_rows)
        summary = summarize(attack_rows, result)
        summary["gradients"] = perturb.gradients if perturb else 0
        summary["gradient_s"] = perturb.gradient_s if perturb else 0.0
        if perturb is not None and perturb._query is not None:
            summary["queries"] = perturb.queries_used
        run = {"params": params, "params_sha256": key, "label": attack.label, "summary": summary,
               "attacked_frames": list(getattr(schedule, "attacked", [])),
               "provenance": {**provenance(params, {"frames_sha256": params["frames_sha256"]}),
                              "device": device if attack.needs_surrogate else None}}
        atomic_write_json(tmp / "run.json", run)
    return RunResult(out_dir, metrics, run, cached=False, attack_rows=attack_rows)


def _gt(seq: TumSequence) -> Path | None:
    return seq.groundtruth_path if seq.groundtruth_path.is_file() else None


def summarize(rows: list[dict], result) -> dict:
    """Per-run summary numbers: attacked fraction, mean perturbation statistics, median inliers."""
    attacked = [r for r in rows if r["attacked"]]
    out: dict[str, Any] = {"n_frames": len(rows), "n_attacked": len(attacked),
                           "attacked_frac": len(attacked) / len(rows) if rows else 0.0}
    for k in ("linf", "l2", "psnr_db", "ssim", "grey_rel_eps", "channel_sign_agreement", "depth_linf_m",
              "depth_mean_abs_m", "depth_linf_sigma", "depth_mean_abs_sigma", "depth_budget_m"):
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
