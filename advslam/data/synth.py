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
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import scipy.fft
from scipy.spatial.transform import Rotation

import advslam
from advslam.data.camera import Camera
from advslam.errors import ConfigError, DataError
from advslam.provenance import atomic_write_json, atomic_write_text, provenance, umask_mode

logger = logging.getLogger(__name__)

#: Bump whenever the rendered bytes change, so cached renders are redone.
SYNTH_VERSION = 1
#: The rendered pinhole: Freiburg-1 intrinsics without distortion.
SYNTH_CAMERA = Camera("synthetic", 517.3, 516.5, 318.6, 255.3)
FPS = 30.0
#: First RGB timestamp (an ordinary Unix time of 2011, like TUM's).
T0 = 1311868164.0
#: Depth beyond this (metres) is stored as 0, like a Kinect's range limit.
MAX_DEPTH_M = 8.0
#: Objects with fewer visible pixels than this get no box.
MIN_BOX_PIXELS = 50
#: The documented motion ranges (mean over a sequence), checked by the tests.
SPEED_RANGE_MPS = (0.22, 0.4)
ANGULAR_RANGE_DPS = (13.0, 25.0)

#: The objects' COCO class names, in object-id order.
CLASSES = ("tv", "laptop", "keyboard", "book", "cup", "bottle", "chair", "potted plant")

_TEX = 1024  # texels per tile side at mip level 0
_MIP_LEVELS = 4
_PAD = 2  # wrapped border around each tile so bilinear sampling never reads a neighbour
_TABLE_TOP = 0.76  # metres above the floor
_ROOM = (2.1, 2.1, 2.7)  # half-extent x, half-extent y, height


# --------------------------------------------------------------------------------------------- textures
# Hand-written: no library ships seeded, tileable procedural textures. Every texture is periodic (FFT noise,
# integer repeat counts, motifs drawn at the 9 wrapped offsets) so sampling wraps without seams.

@lru_cache(maxsize=32)
def _spectrum(beta: float, fmin: float, aniso: float) -> np.ndarray:
    fy = np.fft.fftfreq(_TEX)[:, None] * _TEX
    fx = np.fft.rfftfreq(_TEX)[None, :] * _TEX
    f = np.sqrt((fx * aniso) ** 2 + fy ** 2)
    return np.where(f >= fmin, np.maximum(f, 1e-6) ** -beta, 0.0).astype(np.float32)


def _fractal(rng: np.random.Generator, beta: float = 1.0, fmin: float = 2.0, aniso: float = 1.0) -> np.ndarray:
    """Periodic 1/f^beta noise (zero mean, unit std); ``aniso`` > 1 stretches it along x (grain).

    Spectral synthesis: filtered white noise, periodic by construction, with structure at every scale."""
    white = rng.standard_normal((_TEX, _TEX), dtype=np.float32)
    field = scipy.fft.irfft2(scipy.fft.rfft2(white) * _spectrum(beta, fmin, aniso), s=(_TEX, _TEX))
    return ((field - field.mean()) / (field.std() + 1e-12)).astype(np.float32)


def _lerp(c0, c1, t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)[..., None]
    return (1 - t) * np.asarray(c0, np.float32) + t * np.asarray(c1, np.float32)


def _wrapped(img: np.ndarray, draw) -> None:
    """Call ``draw(img, dx, dy)`` at the 9 periodic offsets, so motifs crossing an edge wrap around."""
    for dy in (-_TEX, 0, _TEX):
        for dx in (-_TEX, 0, _TEX):
            draw(img, dx, dy)


def _cells(rng: np.random.Generator, nx: int, ny: int, grout: int, stagger: bool = False,
           row_jitter: bool = False):
    """Per-texel cell index and a grout mask for a brick/tile/plank grid (rows staggered or jittered)."""
    y, x = np.mgrid[0:_TEX, 0:_TEX]
    ch, cw = _TEX // ny, _TEX // nx
    row = y // ch
    shift = np.zeros_like(y)
    if stagger:
        shift = shift + (row % 2) * (cw // 2)
    if row_jitter:
        shift = shift + rng.integers(0, cw, ny)[row]
    xs = (x + shift) % _TEX
    col = xs // cw
    grout_mask = ((y % ch) < grout) | ((xs % cw) < grout)
    return row * nx + col, grout_mask


def _random_text(rng: np.random.Generator, n: int) -> str:
    letters = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789     "
    return "".join(letters[i] for i in rng.integers(0, len(letters), n))


def _print_text(img: np.ndarray, rng: np.random.Generator, lines: int, scale: tuple[float, float],
                colours: list, thickness: int = 2) -> None:
    """Lines of random text (cv2's Hershey fonts), wrapped; reads as print to a feature detector."""
    y = int(rng.integers(0, 40))
    fonts = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
             cv2.FONT_HERSHEY_TRIPLEX)
    for _ in range(lines):
        s = float(rng.uniform(*scale))
        y += int(40 * s) + int(rng.integers(8, 30))
        x = int(rng.integers(0, _TEX))
        txt = _random_text(rng, int(rng.integers(12, 40)))
        font = fonts[int(rng.integers(len(fonts)))]
        col = tuple(float(c) for c in colours[int(rng.integers(len(colours)))])
        _wrapped(img, lambda im, dx, dy: cv2.putText(im, txt, (x + dx, (y % _TEX) + dy), font, s, col,
                                                     thickness, cv2.LINE_AA))


def _blobs(img: np.ndarray, rng: np.random.Generator, n: int, rmin: int, rmax: int, colours) -> None:
    """Random filled ellipses and rectangles (motifs, logos, figures)."""
    for _ in range(n):
        cx, cy = (int(v) for v in rng.integers(0, _TEX, 2))
        a, b = (int(v) for v in rng.integers(rmin, rmax, 2))
        col = tuple(float(c) for c in colours[int(rng.integers(len(colours)))])
        ang = float(rng.uniform(0, 180))
        if rng.random() < 0.5:
            _wrapped(img, lambda im, dx, dy: cv2.ellipse(im, (cx + dx, cy + dy), (a, b), ang, 0, 360, col, -1,
                                                         cv2.LINE_AA))
        else:
            _wrapped(img, lambda im, dx, dy: cv2.rectangle(im, (cx + dx, cy + dy), (cx + dx + a, cy + dy + b),
                                                           col, -1, cv2.LINE_AA))


def _wood(rng: np.random.Generator, light, dark, rings: int = 9) -> np.ndarray:
    y = np.arange(_TEX, dtype=np.float32)[:, None] / _TEX
    warp = _fractal(rng, beta=1.6, fmin=1)
    grain = _fractal(rng, beta=0.8, fmin=4, aniso=12.0)
    t = 0.5 + 0.5 * np.sin(2 * np.pi * (rings * y + 0.35 * warp))
    t = t ** 1.5 + 0.12 * grain
    return _lerp(light, dark, t) * (1 + 0.05 * _fractal(rng, beta=1.0))[..., None]


def _planks(rng: np.random.Generator) -> np.ndarray:
    wood = _wood(rng, (0.72, 0.52, 0.32), (0.42, 0.26, 0.14), rings=23)
    cell, grout = _cells(rng, 2, 8, grout=3, row_jitter=True)
    tint = rng.uniform(0.75, 1.2, (cell.max() + 1, 3)).astype(np.float32) ** 0.5
    shift = rng.integers(0, _TEX, cell.max() + 1)
    yy, xx = np.mgrid[0:_TEX, 0:_TEX]
    img = wood[yy, (xx + shift[cell]) % _TEX] * tint[cell]
    img[grout] *= 0.35
    return img


def _tiles(rng: np.random.Generator, base, n: int = 8) -> np.ndarray:
    cell, grout = _cells(rng, n, n, grout=6)
    marble = np.abs(np.sin(2 * np.pi * (3 * np.arange(_TEX)[None, :] / _TEX + 0.6 * _fractal(rng, 1.3))))
    tint = rng.uniform(0.8, 1.15, (n * n, 3)).astype(np.float32)
    img = np.asarray(base, np.float32) * tint[cell] * (0.75 + 0.25 * marble ** 0.3)[..., None]
    img *= (1 + 0.08 * _fractal(rng, 1.0))[..., None]
    img[grout] = (0.55, 0.55, 0.5)
    return img


def _bricks(rng: np.random.Generator) -> np.ndarray:
    cell, grout = _cells(rng, 8, 16, grout=7, stagger=True)
    pal = np.array([(0.62, 0.3, 0.22), (0.55, 0.25, 0.2), (0.7, 0.42, 0.3), (0.45, 0.22, 0.18)], np.float32)
    col = pal[rng.integers(0, len(pal), cell.max() + 1)] * rng.uniform(0.8, 1.2, (cell.max() + 1, 1))
    img = col[cell] * (1 + 0.15 * _fractal(rng, 0.9, fmin=8))[..., None]
    img[grout] = (0.7, 0.68, 0.62)
    img *= (1 + 0.1 * _fractal(rng, 1.2))[..., None]
    return img


def _wallpaper(rng: np.random.Generator, bg, motif_colours) -> np.ndarray:
    img = np.ascontiguousarray(_lerp(np.asarray(bg) * 0.85, np.asarray(bg) * 1.1,
                                     0.5 + 0.2 * _fractal(rng, 1.1)))
    _blobs(img, rng, 160, 8, 45, motif_colours)
    _print_text(img, rng, 6, (1.0, 2.2), [(0.2, 0.2, 0.25), (0.5, 0.1, 0.1)], thickness=3)
    return img


def _paper(rng: np.random.Generator, bg=(0.9, 0.88, 0.82)) -> np.ndarray:
    img = np.ascontiguousarray(_lerp(np.asarray(bg) * 0.93, bg, 0.5 + 0.2 * _fractal(rng, 1.0)))
    _blobs(img, rng, 14, 30, 140, [(0.2, 0.35, 0.6), (0.7, 0.2, 0.15), (0.15, 0.5, 0.25), (0.9, 0.7, 0.1)])
    _print_text(img, rng, 40, (0.6, 1.3), [(0.05, 0.05, 0.05), (0.15, 0.15, 0.35)], thickness=2)
    return img


def _screen(rng: np.random.Generator) -> np.ndarray:
    n = _fractal(rng, 1.2)
    u8 = np.clip(128 + 50 * n, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1].astype(np.float32) / 255 * 0.8
    img = np.ascontiguousarray(img)
    _blobs(img, rng, 25, 40, 200, [(0.95, 0.95, 0.95), (0.1, 0.1, 0.12), (0.2, 0.4, 0.8)])
    _print_text(img, rng, 25, (0.7, 1.6), [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)], thickness=2)
    return img


def _keys(rng: np.random.Generator) -> np.ndarray:
    img = np.full((_TEX, _TEX, 3), 0.12, np.float32)
    k = _TEX // 16
    for r in range(16):
        for c in range(16):
            shade = float(rng.uniform(0.22, 0.4))
            cv2.rectangle(img, (c * k + 5, r * k + 5), ((c + 1) * k - 5, (r + 1) * k - 5),
                          (shade, shade, shade * 1.05), -1)
            ch = _random_text(rng, 1).strip() or "#"
            cv2.putText(img, ch, (c * k + 18, r * k + 44), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (0.9, 0.9, 0.9), 2,
                        cv2.LINE_AA)
    return img * (1 + 0.05 * _fractal(rng, 1.0))[..., None]


def _fabric(rng: np.random.Generator, c0, c1) -> np.ndarray:
    y, x = np.mgrid[0:_TEX, 0:_TEX].astype(np.float32)
    weave = np.sin(2 * np.pi * x / 16) * np.sin(2 * np.pi * y / 16)
    t = 0.5 + 0.3 * _fractal(rng, 1.1) + 0.12 * weave
    img = np.ascontiguousarray(_lerp(c0, c1, t))
    _blobs(img, rng, 40, 10, 60, [np.asarray(c1) * 1.3, np.asarray(c0) * 0.6])
    return img


def _foliage(rng: np.random.Generator) -> np.ndarray:
    leaves = _fractal(rng, 0.9, fmin=6)
    veins = np.abs(_fractal(rng, 1.4, fmin=3))
    img = _lerp((0.08, 0.22, 0.05), (0.45, 0.7, 0.2), 0.5 + 0.35 * leaves)
    return img * np.clip(0.6 + veins, 0.6, 1.3)[..., None]


def _stucco(rng: np.random.Generator, bg) -> np.ndarray:
    img = np.ascontiguousarray(_lerp(np.asarray(bg) * 0.7, np.asarray(bg) * 1.1,
                                     0.5 + 0.3 * _fractal(rng, 1.0, fmin=3)))
    _blobs(img, rng, 60, 6, 30, [np.asarray(bg) * 0.55, np.asarray(bg) * 1.2])
    return img


def _label(rng: np.random.Generator, bg) -> np.ndarray:
    img = np.ascontiguousarray(_lerp(np.asarray(bg) * 0.8, bg, 0.5 + 0.25 * _fractal(rng, 1.0)))
    for i in range(6):  # coloured bands (integer count: periodic in v)
        y0 = int(rng.integers(0, _TEX))
        col = tuple(float(c) for c in rng.uniform(0.1, 0.95, 3))
        h = int(rng.integers(20, 90))
        _wrapped(img, lambda im, dx, dy: cv2.rectangle(im, (0 + dx, y0 + dy), (_TEX + dx, y0 + h + dy), col, -1))
    _print_text(img, rng, 30, (0.8, 1.8), [(0.05, 0.05, 0.05), (0.95, 0.95, 0.95)], thickness=2)
    return img


#: Material name -> (texture builder, metres per level-0 texel). The texel sizes make one texel roughly one
#: pixel where each surface is usually seen (objects ~1 m away, walls ~3 m).
_MATERIALS: dict[str, tuple] = {
    "floor": (_planks, 0.0025),
    "wall_a": (lambda r: _wallpaper(r, (0.75, 0.7, 0.55), [(0.35, 0.45, 0.55), (0.6, 0.3, 0.25),
                                                           (0.9, 0.85, 0.7)]), 0.004),
    "wall_b": (_bricks, 0.003),
    "wall_c": (lambda r: _stucco(r, (0.6, 0.68, 0.72)), 0.003),
    "wall_d": (lambda r: _tiles(r, (0.85, 0.82, 0.75), n=8), 0.003),
    "ceiling": (lambda r: _stucco(r, (0.8, 0.8, 0.78)), 0.004),
    "table": (lambda r: _wood(r, (0.78, 0.6, 0.4), (0.45, 0.3, 0.18), rings=31), 0.0015),
    "metal": (lambda r: _lerp((0.3, 0.3, 0.32), (0.65, 0.65, 0.7), 0.5 + 0.25 * _fractal(r, 0.8, 4, 20.0)),
              0.001),
    "screen": (_screen, 0.0008),
    "keys": (_keys, 0.0005),
    "paper": (_paper, 0.0005),
    "cover": (lambda r: _label(r, (0.2, 0.3, 0.55)), 0.0005),
    "label": (lambda r: _label(r, (0.9, 0.9, 0.85)), 0.0004),
    "fabric": (lambda r: _fabric(r, (0.25, 0.3, 0.5), (0.55, 0.6, 0.75)), 0.001),
    "foliage": (_foliage, 0.001),
    "pot": (lambda r: _tiles(r, (0.75, 0.4, 0.25), n=16), 0.0006),
}


def _remap_1d(img: np.ndarray, x: np.ndarray, y: np.ndarray, row: int = 1024) -> np.ndarray:
    """Bilinear samples of ``img`` at flat coordinate arrays (cv2.remap wants 2-D maps < 32767 wide)."""
    n = len(x)
    pad = (-n) % row
    mx = np.pad(x.astype(np.float32), (0, pad)).reshape(-1, row)
    my = np.pad(y.astype(np.float32), (0, pad)).reshape(-1, row)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR).reshape(-1, img.shape[2])[:n]


class _Atlas:
    """All materials' mip-mapped textures in one uint8 image, so a frame needs two cv2.remap calls.

    Each material owns a block of ``_TEX + 2 * _PAD`` rows: level 0 on the left, levels 1.. stacked on the
    right, each tile with a wrapped border so bilinear sampling never reads a neighbour.
    """

    def __init__(self, rng: np.random.Generator):
        self.names = list(_MATERIALS)
        self.texel_m = np.array([_MATERIALS[n][1] for n in self.names], np.float32)
        block = _TEX + 2 * _PAD
        ox, oy, y = [0], [0], 0
        for lv in range(1, _MIP_LEVELS):
            ox.append(block)
            oy.append(y)
            y += (_TEX >> lv) + 2 * _PAD
        self.ox = np.array(ox, np.float32) + _PAD
        self.oy = np.array(oy, np.float32) + _PAD
        self.size = np.array([_TEX >> lv for lv in range(_MIP_LEVELS)], np.float32)
        self.image = np.zeros((len(self.names) * block, block + (_TEX >> 1) + 2 * _PAD, 3), np.uint8)
        for k, (name, seed) in enumerate(zip(self.names, rng.integers(0, 2**63, len(self.names)))):
            tex = np.clip(_MATERIALS[name][0](np.random.default_rng(int(seed))), 0.0, 1.0).astype(np.float32)
            for lv in range(_MIP_LEVELS):
                tile = cv2.copyMakeBorder((tex * 255 + 0.5).astype(np.uint8), _PAD, _PAD, _PAD, _PAD,
                                          cv2.BORDER_WRAP)
                y0, x0 = k * block + oy[lv], ox[lv]
                self.image[y0:y0 + tile.shape[0], x0:x0 + tile.shape[1]] = tile
                # A 2x2 box-filtered mip level keeps the texture periodic (pyrDown reflects at the edges).
                tex = 0.25 * (tex[0::2, 0::2] + tex[1::2, 0::2] + tex[0::2, 1::2] + tex[1::2, 1::2])
        self.block = float(block)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def _level(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, lv: np.ndarray) -> np.ndarray:
        scale = np.float32(0.5) ** lv.astype(np.float32)
        size = self.size[lv]
        # texel centres of level lv sit at (i + 0.5) * 2**lv - 0.5 in level-0 units; wrap into the tile
        x = (u + 0.5) * scale - 0.5
        y = (v + 0.5) * scale - 0.5
        x -= np.floor(x / size) * size
        y -= np.floor(y / size) * size
        return _remap_1d(self.image, x + self.ox[lv], y + self.oy[lv] + mat.astype(np.float32) * np.float32(self.block))

    def sample(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Trilinear (mip-mapped) RGB samples in [0, 1] at level-0 texel coordinates ``u, v``."""
        lo = lod.astype(np.int64)  # lod >= 0, so truncation is floor
        frac = (lod - lo).astype(np.float32)[:, None]
        fine = self._level(mat, u, v, lo).astype(np.float32)
        coarse = self._level(mat, u, v, np.minimum(lo + 1, _MIP_LEVELS - 1)).astype(np.float32)
        return (fine + frac * (coarse - fine)) * np.float32(1 / 255)


# ------------------------------------------------------------------------------------------------- scene

@dataclass
class _Part:
    mesh: object  # open3d.geometry.TriangleMesh in world coordinates
    uv: np.ndarray  # (T, 3, 2) texture coordinates in metres, per triangle vertex
    normals: np.ndarray  # (T, 3, 3) world normals, per triangle vertex
    material: str
    obj: int  # index into CLASSES, or -1 for the room and table


def _surface_uv(verts: np.ndarray, tris: np.ndarray, cylindrical: bool) -> np.ndarray:
    """Per-triangle-vertex (u, v) in metres: box mapping on the triangle's dominant local axis, or
    arc length x height around the local z axis for round surfaces (their caps are box mapped)."""
    p = verts[tris]  # (T, 3, 3)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    sgn = np.sign(n[np.arange(len(n)), axis])[:, None]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    # oriented so that print reads left to right, top down, seen from outside each face
    u = np.select([axis[:, None] == 0, axis[:, None] == 1], [sgn * y, -sgn * x], x)
    v = np.select([axis[:, None] == 2], [-sgn * y], -z)
    uv = np.stack([u, v], axis=2)
    if cylindrical:
        side = axis != 2
        r = np.linalg.norm(p[..., :2], axis=2).mean(axis=1, keepdims=True)
        ang = np.arctan2(y, x)
        wrap = (ang.max(axis=1) - ang.min(axis=1)) > np.pi  # triangles straddling the seam
        ang = np.where(wrap[:, None] & (ang < 0), ang + 2 * np.pi, ang)
        cyl = np.stack([ang * r, -z], axis=2)
        uv = np.where(side[:, None, None], cyl, uv)
    return uv.astype(np.float32)


def _part(mesh, pose: np.ndarray, material: str, obj: int, round_: bool = False) -> _Part:
    """``mesh`` (centred, local frame) moved to ``pose``; texture coordinates stay in the local frame."""
    verts = np.asarray(mesh.vertices).copy()
    tris = np.asarray(mesh.triangles)
    uv = _surface_uv(verts, tris, cylindrical=round_)
    mesh.transform(pose)
    if round_:  # smooth shading for spheres and cylinder sides
        mesh.compute_vertex_normals()
        vn = np.asarray(mesh.vertex_normals)[tris]
    vtx = np.asarray(mesh.vertices)[tris]
    fn = np.cross(vtx[:, 1] - vtx[:, 0], vtx[:, 2] - vtx[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    normals = np.repeat(fn[:, None], 3, axis=1)
    if round_:
        # keep face normals on flat caps, where vertex normals would be averaged with the sides
        smooth = np.abs(fn @ pose[:3, 2]) < 0.9
        normals[smooth] = vn[smooth]
    return _Part(mesh, uv, normals.astype(np.float32), material, obj)


def _pose(x: float, y: float, z: float, yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zx", [yaw_deg, pitch_deg], degrees=True).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


def _box(sx: float, sy: float, sz: float):
    import open3d as o3d

    return o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, -sz / 2))


def _cylinder(r: float, h: float):
    import open3d as o3d

    return o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=48, split=4)


def _sphere(r: float):
    import open3d as o3d

    return o3d.geometry.TriangleMesh.create_sphere(r, resolution=24)


def _build_scene(rng: np.random.Generator) -> list[_Part]:
    """The room, the table and the objects; positions and yaws jitter with the seed."""
    hx, hy, hz = _ROOM
    w = 0.04  # wall thickness
    parts = [
        _part(_box(2 * hx, 2 * hy, w), _pose(0, 0, -w / 2), "floor", -1),
        _part(_box(2 * hx, 2 * hy, w), _pose(0, 0, hz + w / 2), "ceiling", -1),
        _part(_box(w, 2 * hy, hz), _pose(hx + w / 2, 0, hz / 2), "wall_a", -1),
        _part(_box(w, 2 * hy, hz), _pose(-hx - w / 2, 0, hz / 2), "wall_b", -1),
        _part(_box(2 * hx, w, hz), _pose(0, hy + w / 2, hz / 2), "wall_c", -1),
        _part(_box(2 * hx, w, hz), _pose(0, -hy - w / 2, hz / 2), "wall_d", -1),
    ]
    tyaw = float(rng.uniform(-10, 10))
    table = _pose(0, 0, 0, tyaw)

    def on_table(x, y, z, yaw=0.0, pitch=0.0):
        return table @ _pose(x, y, z, yaw, pitch)

    top = _TABLE_TOP
    parts.append(_part(_box(1.4, 0.8, 0.04), on_table(0, 0, top - 0.02), "table", -1))
    for sx in (-0.64, 0.64):
        for sy in (-0.34, 0.34):
            parts.append(_part(_box(0.05, 0.05, top - 0.04), on_table(sx, sy, (top - 0.04) / 2), "table", -1))

    def jit(s=0.03):
        return float(rng.uniform(-s, s))

    def yaw(s=20.0):
        return float(rng.uniform(-s, s))

    # tv: a monitor at the back of the table
    o = CLASSES.index("tv")
    tv = on_table(0.05 + jit(), 0.22 + jit(), top, yaw(12))
    parts += [_part(_box(0.6, 0.04, 0.36), tv @ _pose(0, 0, 0.32), "screen", o),
              _part(_box(0.06, 0.04, 0.16), tv @ _pose(0, 0.02, 0.08), "metal", o),
              _part(_box(0.25, 0.18, 0.015), tv @ _pose(0, 0.0, 0.0075), "metal", o)]
    o = CLASSES.index("keyboard")
    parts.append(_part(_box(0.44, 0.15, 0.025), on_table(0.05 + jit(), -0.08 + jit(), top + 0.0125, yaw(8)),
                       "keys", o))
    o = CLASSES.index("laptop")
    lp = on_table(0.48 + jit(), 0.02 + jit(), top, yaw(25) - 15)
    parts += [_part(_box(0.33, 0.23, 0.02), lp @ _pose(0, 0, 0.01), "keys", o),
              _part(_box(0.33, 0.012, 0.22), lp @ _pose(0, 0.115, 0.02) @ _pose(0, 0, 0.11, 0, -15), "screen",
                    o)]
    o = CLASSES.index("book")
    bk = on_table(-0.45 + jit(), 0.05 + jit(), top, yaw(30))
    parts += [_part(_box(0.17, 0.24, 0.035), bk @ _pose(0, 0, 0.0175), "cover", o),
              _part(_box(0.15, 0.21, 0.03), bk @ _pose(0.01, 0.01, 0.05, 12), "paper", o)]
    o = CLASSES.index("cup")
    parts.append(_part(_cylinder(0.042, 0.1), on_table(-0.25 + jit(), -0.22 + jit(), top + 0.05, yaw(180)),
                       "label", o, round_=True))
    o = CLASSES.index("bottle")
    bt = on_table(0.3 + jit(), 0.28 + jit(), top, yaw(180))
    parts += [_part(_cylinder(0.036, 0.2), bt @ _pose(0, 0, 0.1), "label", o, round_=True),
              _part(_cylinder(0.014, 0.07), bt @ _pose(0, 0, 0.235), "metal", o, round_=True)]
    o = CLASSES.index("chair")
    ch = _pose(-0.25 + jit(0.08), -0.75 + jit(0.05), 0, tyaw + yaw(15))
    parts += [_part(_box(0.45, 0.45, 0.05), ch @ _pose(0, 0, 0.45), "fabric", o),
              _part(_box(0.45, 0.05, 0.45), ch @ _pose(0, -0.2, 0.7), "fabric", o)]
    for sx in (-0.2, 0.2):
        for sy in (-0.2, 0.2):
            parts.append(_part(_box(0.04, 0.04, 0.43), ch @ _pose(sx, sy, 0.215), "metal", o))
    o = CLASSES.index("potted plant")
    pl = _pose(1.35 + jit(0.08), 1.2 + jit(0.08), 0)
    parts += [_part(_cylinder(0.14, 0.3), pl @ _pose(0, 0, 0.15), "pot", o, round_=True),
              _part(_sphere(0.26), pl @ _pose(0, 0, 0.52), "foliage", o, round_=True)]
    return parts


# -------------------------------------------------------------------------------------------- trajectory

#: Mean speeds (over the first 10 s) each seed's hand-held wobble is scaled to; drawn per seed.
_TARGET_SPEED_MPS = (0.27, 0.35)
_TARGET_ANGULAR_DPS = (16.0, 22.0)
_REFERENCE_TIMES = np.arange(300) / FPS


def _sinusoids(rng: np.random.Generator, dims: int, n: int = 4) -> list[tuple[np.ndarray, ...]]:
    """Seeded frequencies (0.2-0.6 Hz), unit-sum amplitudes and phases of ``n`` sinusoids per dimension."""
    out = []
    for _ in range(dims):
        a = rng.uniform(0.5, 1.0, n)
        out.append((rng.uniform(0.2, 0.6, n), a / a.sum(), rng.uniform(0, 2 * np.pi, n)))
    return out


def _eval(waves: list[tuple[np.ndarray, ...]], t: np.ndarray) -> np.ndarray:
    return np.stack([(a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(axis=0)
                     for f, a, ph in waves], axis=1)


def _look_at(pos: np.ndarray, target: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses looking from ``pos`` at ``target``, z up, rolled about the axis."""
    fwd = target - pos
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(fwd, right)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    T = np.tile(np.eye(4), (len(pos), 1, 1))
    T[:, :3, 0] = c * right + s * down
    T[:, :3, 1] = -s * right + c * down
    T[:, :3, 2] = fwd
    T[:, :3, 3] = pos
    return T


def trajectory(times: np.ndarray, seed: int = 0) -> list[np.ndarray]:
    """Camera-to-world 4x4 poses (TUM camera frame: x right, y down, z forward) at ``times`` seconds.

    A slow orbit around the table (radius 1.25 m, height 1.6 m, 0.09-0.13 rad/s) plus seeded low-frequency
    sinusoids on the position, the look-at point and the roll, the way a hand-held Kinect wobbles. The
    wobble amplitudes are scaled (on a fixed 10 s reference, so poses do not depend on ``times``) to give a
    seeded mean speed of 0.27-0.35 m/s and 16-22 deg/s: three random phases alone would spread them 2x.
    """
    rng = np.random.default_rng([seed, 1])
    theta0 = rng.uniform(0, 2 * np.pi)
    omega = rng.choice([-1.0, 1.0]) * rng.uniform(0.09, 0.13)
    pos_w = _sinusoids(rng, 3)
    look_w = _sinusoids(rng, 4)  # target x, y, z and roll
    v_goal = rng.uniform(*_TARGET_SPEED_MPS)
    w_goal = rng.uniform(*_TARGET_ANGULAR_DPS)
    pos_amp = np.array([0.14, 0.14, 0.08])  # metres, relative weights per axis
    look_amp = np.array([0.2, 0.2, 0.08, np.deg2rad(6.0)])

    def poses(t: np.ndarray, kp: float, kl: float) -> np.ndarray:
        theta = theta0 + omega * t
        orbit = np.stack([1.25 * np.cos(theta), 1.25 * np.sin(theta), np.full_like(t, 1.6)], axis=1)
        pos = orbit + kp * pos_amp * _eval(pos_w, t)
        lk = kl * look_amp * _eval(look_w, t)
        target = lk[:, :3] + (0.0, 0.0, _TABLE_TOP + 0.08)
        return _look_at(pos, target, lk[:, 3])

    def solve(stat: str, goal: float, make) -> float:
        lo, hi = 0.0, 4.0  # bisection: the mean speed grows monotonically with the wobble scale
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if motion_statistics(_REFERENCE_TIMES, list(make(mid)))[stat] < goal else (lo, mid)
        return 0.5 * (lo + hi)

    kp = solve("mean_speed_mps", v_goal, lambda k: poses(_REFERENCE_TIMES, k, 1.0))
    kl = solve("mean_angular_dps", w_goal, lambda k: poses(_REFERENCE_TIMES, kp, k))
    return list(poses(np.asarray(times, np.float64), kp, kl))


def motion_statistics(timestamps: np.ndarray, poses: list[np.ndarray],
                      window_s: float | None = None) -> dict[str, float]:
    """Mean/max translational (m/s) and angular (deg/s) speed between consecutive poses, path length.

    ``window_s`` measures between poses at least that far apart instead (TUM's published speeds match
    ``window_s=1.0``: at 100 Hz the motion-capture jitter inflates the angular speed of fr1_desk by half).
    """
    ts = np.asarray(timestamps, np.float64)
    P = np.stack(poses)
    if window_s:
        keep = [0]
        for i in range(1, len(ts)):
            if ts[i] - ts[keep[-1]] >= window_s - 1e-9:
                keep.append(i)
        ts, P = ts[keep], P[keep]
    if len(ts) < 2:
        raise ValueError(f"motion statistics need two poses, got {len(ts)} (window_s={window_s})")
    dt = np.diff(ts)
    step = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("nji,njk->nik", P[:-1, :3, :3], P[1:, :3, :3])  # R_i^T R_{i+1}
    ang = np.rad2deg(Rotation.from_matrix(rel).magnitude())
    return {"mean_speed_mps": float(np.mean(step / dt)), "max_speed_mps": float(np.max(step / dt)),
            "mean_angular_dps": float(np.mean(ang / dt)), "max_angular_dps": float(np.max(ang / dt)),
            "path_length_m": float(step.sum()), "rotation_deg": float(ang.sum()),
            "duration_s": float(ts[-1] - ts[0])}


# --------------------------------------------------------------------------------------------- rendering

class _Renderer:
    """The ray-casting scene and the per-triangle lookup tables, built once per sequence."""

    def __init__(self, seed: int, camera: Camera = SYNTH_CAMERA, nthreads: int = 0):
        import open3d as o3d

        tex_rng, scene_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.cam = camera
        self.nthreads = nthreads
        self.atlas = _Atlas(tex_rng)
        parts = _build_scene(scene_rng)
        self.scene = o3d.t.geometry.RaycastingScene()
        offsets, tables, mats, objs = [], [], [], []
        n_tri = 0
        for p in parts:
            gid = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(p.mesh))
            if gid != len(offsets):
                raise RuntimeError(f"RaycastingScene gave geometry id {gid}, expected {len(offsets)}")
            m = self.atlas.index(p.material)
            offsets.append(n_tri)
            n_tri += len(p.uv)
            # a random texture offset per part, so parts sharing a material do not look identical
            uv = p.uv / self.atlas.texel_m[m] + scene_rng.uniform(0, _TEX, 2).astype(np.float32)
            # one row per triangle: [uv, normal, texel, material] at vertex 0, then the edges to vertices 1
            # and 2, so a hit's attributes are row[:6] + b1 * row[6:12] + b2 * row[12:18] (one gather)
            attr = np.concatenate([uv, p.normals], axis=2)  # (T, 3, 5)
            tables.append(np.concatenate([
                attr[:, 0], np.full((len(uv), 1), m, np.float32),
                attr[:, 1] - attr[:, 0], np.zeros((len(uv), 1), np.float32),
                attr[:, 2] - attr[:, 0], np.zeros((len(uv), 1), np.float32)], axis=1))
            mats.append(m)
            objs.append(p.obj)
        self.tri_offset = np.array(offsets, np.int64)
        self.table = np.ascontiguousarray(np.concatenate(tables).astype(np.float32))
        self.geom_object = np.array(objs, np.int16)
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        # z = 1 directions, so the ray parameter of a hit is its depth along the optical axis
        self.dx = ((u - camera.cx) / camera.fx).astype(np.float32).ravel()
        self.dy = ((v - camera.cy) / camera.fy).astype(np.float32).ravel()
        self.inv_norm = (1 / np.sqrt(self.dx.astype(np.float64) ** 2 + self.dy ** 2 + 1)).astype(np.float32)
        self.rays = np.empty((len(self.dx), 6), np.float32)
        self.light = np.array([0.4, -0.3, _ROOM[2] - 0.2], np.float32)
        self.fill = np.array([-0.48, 0.6, 0.64], np.float32)  # a dim window light from the other side

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3), z-depth float32 metres (inf = no hit) and object id (-1 = none) images."""
        import open3d as o3d

        H, W = self.cam.height, self.cam.width
        R = T_wc[:3, :3].astype(np.float32)
        self.rays[:, :3] = T_wc[:3, 3]
        for k in range(3):  # R @ (dx, dy, 1), column by column (a (N,3)@(3,3) matmul is far slower)
            self.rays[:, 3 + k] = self.dx * R[k, 0] + self.dy * R[k, 1] + R[k, 2]
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(self.rays), nthreads=self.nthreads)
        z = ans["t_hit"].numpy()
        hit = np.isfinite(z)
        sel = slice(None) if hit.all() else np.nonzero(hit)[0]  # a closed room: normally every ray hits
        gid = ans["geometry_ids"].numpy()[sel].astype(np.int64)
        rows = self.table[self.tri_offset[gid] + ans["primitive_ids"].numpy()[sel]]
        # Embree's barycentrics: point = (1 - b1 - b2) v0 + b1 v1 + b2 v2
        bary = ans["primitive_uvs"].numpy()[sel]
        att = rows[:, :6] + bary[:, :1] * rows[:, 6:12] + bary[:, 1:] * rows[:, 12:18]
        nx, ny, nz = att[:, 2], att[:, 3], att[:, 4]
        inv = self.inv_norm[sel]
        dx, dy, dz = self.rays[sel, 3], self.rays[sel, 4], self.rays[sel, 5]
        zs = z[sel]
        # unit normal, turned to face the viewer (walls are seen from inside their boxes)
        cos_raw = (nx * dx + ny * dy + nz * dz) * inv
        flip = -np.sign(cos_raw + 1e-12) / np.sqrt(nx * nx + ny * ny + nz * nz + 1e-12)
        nx, ny, nz = nx * flip, ny * flip, nz * flip
        cos_view = np.abs(cos_raw * flip)
        # mip level from the pixel footprint on the surface (isotropic approximation of the ellipse)
        footprint = zs / (inv * np.float32(self.cam.fx) * np.sqrt(np.maximum(cos_view, 0.15)))
        mat = att[:, 5].astype(np.int64)
        lod = np.clip(np.log2(np.maximum(footprint / self.atlas.texel_m[mat], 1e-6)), 0, _MIP_LEVELS - 1.001)
        albedo = self.atlas.sample(mat, att[:, 0], att[:, 1], lod)
        o = self.rays[0, :3]
        lx = self.light[0] - (o[0] + zs * dx)
        ly = self.light[1] - (o[1] + zs * dy)
        lz = self.light[2] - (o[2] + zs * dz)
        ld2 = lx * lx + ly * ly + lz * lz
        lam = np.maximum(nx * lx + ny * ly + nz * lz, 0) / np.sqrt(ld2)
        fill = np.maximum(nx * self.fill[0] + ny * self.fill[1] + nz * self.fill[2], 0)
        shade = 0.3 + 1.35 * lam / (1 + ld2 / 9.0) + 0.2 * fill
        rgb = np.zeros((H * W, 3), np.uint8)
        rgb[sel] = np.minimum(albedo * (255 * shade)[:, None] + 0.5, 255)
        obj = np.full(H * W, -1, np.int16)
        obj[sel] = self.geom_object[gid]
        return rgb.reshape(H, W, 3), z.reshape(H, W), obj.reshape(H, W)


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
    renderer = _Renderer(seed, nthreads=nthreads)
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
    from advslam.paths import cache_dir

    base = Path(root) if root is not None else cache_dir() / "synth"
    return render_sequence(base / f"n{frames}_s{seed}", frames=frames, seed=seed)
