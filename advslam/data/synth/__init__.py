"""A synthetic indoor RGB-D sequence in TUM layout, ray cast on the CPU with Open3D.

A textured room (floor, four walls, ceiling) holds a table and eight COCO-class objects on and around it;
a handheld-like camera circles the table, looking at it. Every frame is ray cast with
``open3d.t.geometry.RaycastingScene`` (Embree, headless, no OpenGL): the hit's geometry id, triangle id and
barycentric coordinates look up per-vertex texture coordinates (metres on the surface) and smooth normals,
the texture is sampled from a mip-mapped atlas of seeded procedural textures and shaded Lambertian +
ambient. The groundtruth is exact (the poses rendered are the ones written), depth is registered to RGB,
and ``objects.json`` holds each frame's 2-D boxes of the visible objects, an oracle detector.

Output layout (``TumSequence`` reads it as any TUM sequence)::

    rgb/TS.png  depth/TS.png  rgb.txt  depth.txt  groundtruth.txt  camera.json  objects.json  synth.json

Camera motion (seeded sinusoids on a slow orbit, 30 Hz): over 300 frames the mean translational speed lies in
:data:`SPEED_RANGE_MPS` and the mean angular speed in :data:`ANGULAR_RANGE_DPS` for every seed; TUM fr1_desk
has 0.41 m/s and 23 deg/s, fr1_xyz 0.24 m/s and 9 deg/s.

Modules: :mod:`.textures` (procedural materials), :mod:`.atlas` (mip-mapped sampling), :mod:`.scene` (meshes),
:mod:`.trajectory` (camera motion), :mod:`.render` (one frame); this one writes the sequence.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

import advslam
from advslam.data.synth.render import SYNTH_CAMERA, Renderer
from advslam.data.synth.scene import CLASSES
from advslam.data.synth.trajectory import ANGULAR_RANGE_DPS, FPS, SPEED_RANGE_MPS, motion_statistics, trajectory
from advslam.errors import ConfigError, DataError
from advslam.core.provenance import atomic_write_json, atomic_write_text, provenance, umask_mode

__all__ = ["ANGULAR_RANGE_DPS", "CLASSES", "FPS", "MAX_DEPTH_M", "MIN_BOX_PIXELS", "SPEED_RANGE_MPS", "SYNTH_CAMERA",
           "SYNTH_VERSION", "T0", "ensure_synthetic", "motion_statistics", "render_sequence", "trajectory"]

logger = logging.getLogger(__name__)

#: Bump whenever the rendered bytes change, so cached renders are redone.
SYNTH_VERSION = 1
#: First RGB timestamp (an ordinary Unix time of 2011, like TUM's).
T0 = 1311868164.0
#: Depth beyond this (metres) is stored as 0, like a Kinect's range limit.
MAX_DEPTH_M = 8.0
#: Objects with fewer visible pixels than this get no box.
MIN_BOX_PIXELS = 50


def _boxes(obj: np.ndarray) -> list[dict]:
    """Inclusive-exclusive pixel boxes of the objects with at least MIN_BOX_PIXELS visible pixels."""
    counts = np.bincount(obj.ravel() + 1, minlength=len(CLASSES) + 1)[1:]
    out = []
    for k in np.nonzero(counts >= MIN_BOX_PIXELS)[0]:
        m = obj == k
        ys = np.nonzero(m.any(axis=1))[0]
        xs = np.nonzero(m.any(axis=0))[0]
        out.append({"class": CLASSES[k], "box": [int(xs[0]), int(ys[0]), int(xs[-1]) + 1, int(ys[-1]) + 1],
                    "pixels": int(counts[k])})
    return out


def _params(frames: int, seed: int) -> dict:
    return {"frames": frames, "seed": seed, "fps": FPS, "camera": SYNTH_CAMERA.to_dict(),
            "max_depth_m": MAX_DEPTH_M, "synth_version": SYNTH_VERSION}


def _is_complete(out: Path, params: dict) -> bool:
    try:
        meta = json.loads((out / "synth.json").read_text())
    except (OSError, ValueError):
        return False
    return meta.get("params") == params and meta.get("advslam") == advslam.__version__


def _write_pngs(items: list[tuple[Path, np.ndarray]]) -> None:
    for path, img in items:
        if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise DataError(f"{path}: cv2.imwrite failed (disk full or not writable?)")


def _fmt(ts: float) -> str:
    return f"{ts:.6f}"


def _write(tmp: Path, frames: int, seed: int, nthreads: int) -> dict:
    from tqdm import tqdm

    rng = np.random.default_rng([seed, 2])
    renderer = Renderer(seed, nthreads=nthreads)
    (tmp / "rgb").mkdir()
    (tmp / "depth").mkdir()
    rgb_ts = [_fmt(T0 + i / FPS) for i in range(frames)]
    # Depth stamps trail RGB by 2-9 ms, as a Kinect's do, so TumSequence's association is exercised; the
    # depth is still rendered at the RGB pose (registered RGB-D, like TUM's).
    depth_ts = [_fmt(float(s) + rng.uniform(0.002, 0.009)) for s in rgb_ts]
    poses = trajectory(np.array([float(s) for s in rgb_ts]) - T0, seed)
    gt_lines = []
    for s, T in zip(rgb_ts, poses):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        q = q if q[3] >= 0 else -q
        gt_lines.append(f"{s} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)))
    # Render the poses exactly as groundtruth.txt states them (after the text round trip).
    parsed = [np.array([float(v) for v in line.split()[1:]]) for line in gt_lines]
    frames_meta = []
    t_start, c_start = time.perf_counter(), time.process_time()
    # PNG encoding (cv2 releases the GIL) overlaps with the next frame's ray casting; one frame in flight.
    pending: Future | None = None
    with ThreadPoolExecutor(max_workers=1) as pool:
        for i in tqdm(range(frames), desc="synth", unit="frame", disable=None):
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(parsed[i][3:]).as_matrix()
            T[:3, 3] = parsed[i][:3]
            rgb, z, obj = renderer.render(T)
            valid = np.isfinite(z) & (z <= MAX_DEPTH_M)
            depth = np.round(np.where(valid, z, 0) * SYNTH_CAMERA.depth_factor).astype(np.uint16)
            frames_meta.append({"timestamp": float(rgb_ts[i]), "rgb": f"rgb/{rgb_ts[i]}.png",
                                "objects": _boxes(obj)})
            if pending is not None:
                pending.result()
            pending = pool.submit(_write_pngs, [(tmp / "rgb" / f"{rgb_ts[i]}.png", rgb[..., ::-1]),
                                                (tmp / "depth" / f"{depth_ts[i]}.png", depth)])
        if pending is not None:
            pending.result()
    per_frame = (time.perf_counter() - t_start) / frames
    cpu_per_frame = (time.process_time() - c_start) / frames
    src = f"# file: 'advslam synthetic sequence, seed {seed}, {frames} frames'"
    atomic_write_text(tmp / "rgb.txt", "\n".join(
        ["# color images", src, "# timestamp filename"] + [f"{s} rgb/{s}.png" for s in rgb_ts]) + "\n")
    atomic_write_text(tmp / "depth.txt", "\n".join(
        ["# depth maps", src, "# timestamp filename"] + [f"{s} depth/{s}.png" for s in depth_ts]) + "\n")
    atomic_write_text(tmp / "groundtruth.txt", "\n".join(
        ["# ground truth trajectory", src, "# timestamp tx ty tz qx qy qz qw"] + gt_lines) + "\n")
    atomic_write_json(tmp / "camera.json", SYNTH_CAMERA.to_dict())
    atomic_write_json(tmp / "objects.json", {"classes": list(CLASSES), "frames": frames_meta})
    stats = motion_statistics(np.array([float(s) for s in rgb_ts]), poses) if frames > 1 else {}
    logger.info("rendered %d synthetic frames: %.1f ms/frame wall, %.1f ms/frame CPU; motion %s", frames,
                per_frame * 1e3, cpu_per_frame * 1e3, stats)
    return stats


def render_sequence(out_dir: str | Path, frames: int = 300, seed: int = 0, nthreads: int = 0) -> Path:
    """Render the synthetic sequence into ``out_dir`` (TUM layout) and return its path.

    Deterministic for a seed. Atomic: rendered into a hidden sibling directory that is renamed at the end.
    An ``out_dir`` that already holds a complete render with the same parameters is returned as is; one with
    an older or different synthetic render is replaced; any other non-empty directory is an error.
    ``nthreads`` is Open3D's ray-casting thread count (0 = all cores); it does not change the output.
    """
    if not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ConfigError(f"frames={frames!r}: the synthetic sequence needs a positive whole number of frames")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed={seed!r}: the seed must be a non-negative integer")
    frames, seed = int(frames), int(seed)
    out = Path(out_dir).expanduser().absolute()
    params = _params(frames, seed)
    if _is_complete(out, params):
        logger.info("%s: complete synthetic render with the same parameters, reusing it", out)
        return out
    if out.exists() and any(out.iterdir()) and not (out / "synth.json").is_file():
        raise DataError(f"{out}: exists and is not a synthetic render (no synth.json); refusing to overwrite "
                        "it - pick another output directory or remove it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        umask_mode(tmp)
        stats = _write(tmp, frames, seed, nthreads)
        meta = {"generator": "advslam.data.synth", "advslam": advslam.__version__, "params": params,
                "classes": list(CLASSES), "motion": stats,
                "provenance": provenance(params)}
        atomic_write_json(tmp / "synth.json", meta)  # last: its presence marks a complete render
        if out.exists():
            if _is_complete(out, params):  # another process finished the same render meanwhile
                shutil.rmtree(tmp)
                return out
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.replace(out, old / "seq")
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def ensure_synthetic(frames: int = 300, seed: int = 0, root: str | Path | None = None) -> Path:
    """The synthetic sequence ``n{frames}_s{seed}`` under ``root`` (default ``cache_dir()/synth``),
    rendered first if it is missing or stale."""
    from advslam.core.paths import cache_dir

    base = Path(root) if root is not None else cache_dir() / "synth"
    return render_sequence(base / f"n{frames}_s{seed}", frames=frames, seed=seed)
