"""Reading sequences in the TUM RGB-D layout.

A sequence directory holds ``rgb.txt``, ``depth.txt`` (``timestamp filename`` per line) and optionally
``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``); ``#`` starts a comment. Every RGB image is a frame:
it gets the depth image nearest in time within ``max_difference`` (0.02 s, TUM's associate.py default), and
a groundtruth pose interpolated at its RGB timestamp. A depth image may serve two RGB frames when the
Kinect dropped one (6 of the first 150 fr1_xyz frames); ``one_to_one=True`` applies associate.py's stricter
rule instead (greedy one-to-one pairs, closest first), which drops those RGB frames.
Images are read lazily, one frame at a time.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from advslam.data.camera import Camera, camera_for
from advslam.errors import DataError

logger = logging.getLogger(__name__)

#: TUM's associate.py default: rgb and depth closer than this (seconds) may be paired. The pairs are used as
#: they are, as ORB-SLAM2 and the TUM tools use them: re-expressing each depth image at its colour image's
#: time with the groundtruth motion (an oracle; offsets of 5.5 ms mean, 13.6 ms max on the fr1_rpy head)
#: did not lower the ATE (xfeat/full, seed 0: 0.0268 m as recorded, 0.0273 rotation only, 0.0277 full
#: motion; ``benchmarks/depth_sync.py``), so an estimated compensation would not either.
MAX_DIFFERENCE = 0.02
#: Groundtruth is interpolated only between samples closer than this (seconds) to each other.
MAX_GT_GAP = 0.1


@dataclass
class Frame:
    """One associated RGB-D frame."""

    index: int
    timestamp: float
    rgb: np.ndarray  #: uint8, HxWx3, RGB order
    depth: np.ndarray  #: float32 metres, HxW, 0 = invalid
    pose: np.ndarray | None  #: 4x4 camera-to-world groundtruth, or None where there is none
    rgb_path: Path | None = None
    depth_path: Path | None = None
    #: ``rgb`` is the image as decoded from ``rgb_path`` (False once an attack swapped in another): what
    #: runs may share the front end's features of (:mod:`advslam.slam.feature_cache`)
    recorded: bool = True

    def replace(self, **changes) -> "Frame":
        """A copy with some fields changed (the attack code swaps in perturbed images)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if "rgb" in changes and changes["rgb"] is not self.rgb:
            d["recorded"] = False
        d.update(changes)
        return Frame(**d)


#: How a repeated timestamp is resolved: ``later``, the later row wins (TUM's associate.py and evaluate_ate.py
#: read a list into a dictionary); ``all``, every row is kept in order (evo reads every row; its association
#: then picks among the repeats by nearest stamp).
REPEATS = ("later", "all")
_WARNED: set[tuple[str, int]] = set()  # (file, repeats) already warned about in this process


def _read_list(path: Path, n_values: int | None, repeats: str = "later") -> list[tuple[int, float, list[str]]]:
    """Parse a TUM list file into ``(line_no, timestamp, fields)``: the one reading rule for ``rgb.txt``,
    ``depth.txt``, ``groundtruth.txt`` and trajectory estimates, which accepts what TUM's tools and evo accept
    on real files and refuses what is broken with one line naming ``file:line`` and the value.

    Accepted: ``#`` comment lines anywhere (indented too), blank lines, CRLF endings, a UTF-8 byte-order mark,
    a missing final newline, spaces, tabs or commas between fields in any number, stamps in scientific
    notation; a timestamp equal to the one before (the official fr2 groundtruth files repeat stamps, e.g.
    fr2_desk's lines 10862-10863), resolved by ``repeats`` (:data:`REPEATS`) with one warning naming the file,
    how many stamps repeat and the first line. Refused: a timestamp that is not a finite number or goes back in
    time (an unsorted file), a line with the wrong number of fields, a file with no entries."""
    if repeats not in REPEATS:
        raise ValueError(f"repeats={repeats!r}; choose one of {REPEATS}")
    if not path.is_file():
        raise DataError(f"{path}: file not found; a TUM sequence directory needs rgb.txt, depth.txt "
                        "(and groundtruth.txt for evaluation) - download it with `advslam download`")
    rows: list[tuple[int, float, list[str]]] = []
    repeated: list[int] = []
    for no, line in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            ts = float(fields[0])
        except ValueError:
            raise DataError(f"{path}:{no}: timestamp {fields[0]!r} is not a number") from None
        if not np.isfinite(ts):
            raise DataError(f"{path}:{no}: timestamp {fields[0]!r} is not a finite number")
        rest = fields[1:]
        if n_values is None and len(rest) != 1:
            raise DataError(f"{path}:{no}: expected 'timestamp filename', got {line!r}")
        if n_values is not None:
            if len(rest) != n_values:
                raise DataError(f"{path}:{no}: expected a timestamp and {n_values} numbers "
                                f"(tx ty tz qx qy qz qw), got {len(rest)} values in {line!r}")
            try:
                [float(v) for v in rest]
            except ValueError:
                raise DataError(f"{path}:{no}: non-numeric value in {line!r}") from None
        if rows and ts < rows[-1][1]:
            raise DataError(f"{path}:{no}: unsorted timestamp {ts:.6f} goes back in time (line {rows[-1][0]} has "
                            f"{rows[-1][1]:.6f}); TUM list files are in time order - sort the file")
        if rows and ts == rows[-1][1]:
            repeated.append(no)
            if repeats == "later":
                rows[-1] = (no, ts, rest)
                continue
        rows.append((no, ts, rest))
    if not rows:
        raise DataError(f"{path}: no entries (only comments or blank lines)")
    if repeated and (str(path.resolve()), len(repeated)) not in _WARNED:
        _WARNED.add((str(path.resolve()), len(repeated)))  # once per file and process: a run reads it twice
        logger.warning("%s: %d timestamp(s) repeat the line before (first at line %d); accepted as TUM's tools "
                       "and evo accept them: a sequence keeps the later row (TUM's associate.py), an evaluation "
                       "gives evo every row", path, len(repeated), repeated[0])
    return rows


def associate(a: np.ndarray, b: np.ndarray, max_difference: float = MAX_DIFFERENCE,
              offset: float = 0.0, one_to_one: bool = False) -> list[tuple[int, int]]:
    """Pairs ``(i, j)`` with ``|a[i] - (b[j] + offset)| < max_difference`` for sorted timestamp arrays.

    Default: each ``a[i]`` with its nearest ``b[j]``. ``one_to_one``: TUM associate.py's rule (each index
    used once, closest pairs first), over a window search instead of all pairs.
    """
    b = b + offset
    if not one_to_one:
        k = np.clip(np.searchsorted(b, a), 1, max(len(b) - 1, 1))
        nearest = np.where(np.abs(a - b[k - 1]) <= np.abs(a - b[np.minimum(k, len(b) - 1)]), k - 1, k)
        nearest = np.minimum(nearest, len(b) - 1)
        return [(i, int(j)) for i, j in enumerate(nearest) if abs(a[i] - b[j]) < max_difference]
    cand: list[tuple[float, int, int]] = []
    lo = np.searchsorted(b, a - max_difference, side="left")
    hi = np.searchsorted(b, a + max_difference, side="right")
    for i in range(len(a)):
        for j in range(lo[i], hi[i]):
            d = abs(a[i] - b[j])
            if d < max_difference:
                cand.append((d, i, j))
    cand.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


#: A quaternion shorter than this cannot be normalised into a rotation.
MIN_QUATERNION_NORM = 1e-6


def read_pose_file(path: str | Path, repeats: str = "later") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line numbers (N,), timestamps (N,) and ``tx ty tz qx qy qz qw`` rows (N, 7) of a TUM trajectory file
    (groundtruth or an estimate), read by :func:`_read_list`'s rule (``repeats``: how a repeated timestamp is
    resolved): at least two poses, finite values and non-zero quaternions, else a :class:`DataError` naming
    the line (scipy and evo would fail much later, inside Slerp or an SVD)."""
    path = Path(path)
    rows = _read_list(path, n_values=7, repeats=repeats)
    if len(rows) < 2:
        raise DataError(f"{path}: {len(rows)} pose(s); a trajectory needs at least two")
    lines = np.array([r[0] for r in rows])
    ts = np.array([r[1] for r in rows])
    vals = np.array([[float(v) for v in r[2]] for r in rows])
    finite = np.isfinite(ts) & np.isfinite(vals).all(axis=1)
    for k in np.flatnonzero(~finite)[:1]:
        no, _, fields = rows[k]
        bad = next(v for v in (repr(float(ts[k])), *fields) if not np.isfinite(float(v)))
        raise DataError(f"{path}:{no}: non-finite value {bad!r} in a pose; every value must be a finite number")
    for k in np.flatnonzero(np.linalg.norm(vals[:, 3:7], axis=1) < MIN_QUATERNION_NORM)[:1]:
        raise DataError(f"{path}:{rows[k][0]}: zero quaternion (qx qy qz qw = {' '.join(rows[k][2][3:])}); "
                        "a pose needs a unit quaternion - fix or drop the line")
    return lines, ts, vals


def read_groundtruth(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (N,) and ``tx ty tz qx qy qz qw`` rows (N, 7) of a TUM trajectory file, checked as
    :func:`read_pose_file` checks them, one pose per timestamp (a repeated one: the later row)."""
    _, ts, vals = read_pose_file(path)
    return ts, vals


def pose_matrix(tq: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix from ``tx ty tz qx qy qz qw``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(tq[3:7]).as_matrix()
    T[:3, 3] = tq[:3]
    return T


def interpolate_poses(gt_ts: np.ndarray, gt: np.ndarray, query: np.ndarray,
                      max_gap: float = MAX_GT_GAP) -> list[np.ndarray | None]:
    """Groundtruth poses at ``query`` times: linear translation, slerp rotation; None outside/gaps."""
    rots = Rotation.from_quat(gt[:, 3:7])
    slerp = Slerp(gt_ts, rots)
    out: list[np.ndarray | None] = []
    for t in query:
        k = int(np.searchsorted(gt_ts, t))
        if k == 0 or k >= len(gt_ts):
            exact = k < len(gt_ts) and gt_ts[k] == t
            out.append(pose_matrix(gt[k]) if exact else None)
            continue
        t0, t1 = gt_ts[k - 1], gt_ts[k]
        if t1 - t0 > max_gap:
            out.append(None)
            continue
        w = (t - t0) / (t1 - t0)
        T = np.eye(4)
        T[:3, 3] = (1 - w) * gt[k - 1, :3] + w * gt[k, :3]
        T[:3, :3] = slerp([t]).as_matrix()[0]
        out.append(T)
    return out


class TumSequence(Sequence[Frame]):
    """A TUM RGB-D sequence directory as a lazy sequence of :class:`Frame`.

    ``camera`` is a :class:`Camera`, a camera name, or None to read ``camera.json`` from the directory or
    infer the Freiburg sensor from the directory name.
    """

    def __init__(self, root: str | Path, camera: Camera | str | None = None,
                 max_difference: float = MAX_DIFFERENCE, start: int = 0, max_frames: int | None = None,
                 one_to_one: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: sequence directory not found")
        # A negative start or length would silently run on another frame range (Python slicing).
        if isinstance(start, bool) or not isinstance(start, (int, np.integer)) or start < 0:
            raise DataError(f"{self.root}: start={start!r} must be a frame index >= 0")
        if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer))
                                       or max_frames < 1):
            raise DataError(f"{self.root}: max_frames={max_frames!r} must be a whole number >= 1, or None for all")
        self.camera = self._resolve_camera(camera)
        self.max_difference = max_difference
        rgb_rows = _read_list(self.root / "rgb.txt", None)
        depth_rows = _read_list(self.root / "depth.txt", None)
        rgb_ts = np.array([r[1] for r in rgb_rows])
        depth_ts = np.array([r[1] for r in depth_rows])
        pairs = associate(rgb_ts, depth_ts, max_difference, one_to_one=one_to_one)
        if not pairs:
            nearest = float(np.min(np.abs(rgb_ts[:, None] - depth_ts[None, :])))
            raise DataError(f"{self.root}: no rgb/depth pair within max_difference={max_difference} s "
                            f"(closest pair is {nearest:.4f} s apart); check the timestamps in rgb.txt and "
                            "depth.txt or raise max_difference")
        pairs = pairs[start:]
        if max_frames is not None:
            pairs = pairs[:max_frames]
        self._entries: list[tuple[float, Path, Path, str]] = []
        for i, j in pairs:
            rno, ts, (rname,) = rgb_rows[i]
            dno, _, (dname,) = depth_rows[j]
            rp, dp = self.root / rname, self.root / dname
            for p, lst, no in ((rp, "rgb.txt", rno), (dp, "depth.txt", dno)):
                if not p.is_file():
                    raise DataError(f"{self.root / lst}:{no}: image {p} not found; re-extract the sequence")
            self._entries.append((ts, rp, dp, f"rgb.txt:{rno}"))
        self.timestamps = np.array([e[0] for e in self._entries])
        gt_path = self.root / "groundtruth.txt"
        if gt_path.is_file():
            gt_ts, gt = read_groundtruth(gt_path)
            self.poses = interpolate_poses(gt_ts, gt, self.timestamps)
        else:
            self.poses = [None] * len(self._entries)
        logger.debug("%s: %d associated frames", self.root, len(self))

    def _resolve_camera(self, camera: Camera | str | None) -> Camera:
        if isinstance(camera, Camera):
            return camera
        if camera is not None:
            return camera_for(camera)
        cj = self.root / "camera.json"
        if cj.is_file():
            try:
                doc = json.loads(cj.read_text(encoding="utf-8-sig"))
            except ValueError as exc:
                raise DataError(f"{cj}: not valid JSON ({exc})") from None
            return Camera.from_dict(doc, source=str(cj))
        return camera_for(self.root.resolve().name)

    @property
    def name(self) -> str:
        return self.root.resolve().name

    @property
    def groundtruth_path(self) -> Path:
        return self.root / "groundtruth.txt"

    def image_paths(self) -> list[tuple[Path, Path]]:
        """The (rgb, depth) image files of the frames, in order."""
        return [(rp, dp) for _, rp, dp, _ in self._entries]

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        ts, rp, dp, _ = self._entries[i]
        return Frame(index=i, timestamp=ts, rgb=self._read_rgb(rp), depth=self._read_depth(dp),
                     pose=self.poses[i], rgb_path=rp, depth_path=dp)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def _check_size(self, path: Path, img: np.ndarray) -> None:
        h, w = img.shape[:2]
        if (w, h) != (self.camera.width, self.camera.height):
            raise DataError(f"{path}: image is {w}x{h}, but camera {self.camera.name} is "
                            f"{self.camera.width}x{self.camera.height}; wrong camera or resized file")

    def _read_rgb(self, path: Path) -> np.ndarray:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"{path}: cannot decode image (corrupt or truncated PNG); re-extract the sequence")
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
            raise DataError(f"{path}: RGB image must be 8-bit with 3 channels, got dtype {img.dtype} "
                            f"and shape {img.shape}")
        self._check_size(path, img)
        return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB

    def _read_depth(self, path: Path) -> np.ndarray:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"{path}: cannot decode depth image (corrupt or truncated PNG)")
        if img.dtype != np.uint16 or img.ndim != 2:
            raise DataError(f"{path}: depth image must be 16-bit single-channel PNG "
                            f"({self.camera.depth_factor:g} units per metre), got dtype {img.dtype} "
                            f"and shape {img.shape}")
        self._check_size(path, img)
        return img.astype(np.float32) / np.float32(self.camera.depth_factor)
