"""The perturbation bank: every surrogate gradient is computed once and reused by every experiment.

Gradients dominate the study's cost (InceptionResNetV2 at 640x480 takes seconds per frame on a CPU), and
the same frames are attacked at many budgets. Entries are content-addressed: the sha256 of the frame's
pixels, the surrogate's ``cache_key()`` (spec, weights hash, resolution), the attack parameters and
``CODE_VERSION``. What is stored:

- FGSM: sign(grad) once per frame, as two packed bit planes (positive, negative; a zero gradient stays 0).
  sign(grad) does not depend on eps, so all budgets derive from one gradient: delta = eps * sign.
- PGD / MI-FGSM / DI-FGSM: delta itself per (eps, steps, alpha, target, random start, seed), as float16
  (error < 2e-4, a twentieth of a grey level at eps 0.3), clamped back into [-eps, eps] on load.
- noise: nothing (it is seeded and costs no gradient).

Layout: ``cache_root/<surrogate key>/<frame sha>-<method>-<entry key>.npz``, one file per (frame, key),
written atomically (temp file + os.replace), so an interrupted build leaves whole entries only and resumes
where it stopped. Each entry stores its key and a sha256 of its payload; an entry that fails to load or
verify is logged, deleted and recomputed, never used.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
import zipfile
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from advslam.attacks.base import to_tensor
from advslam.attacks.checks import check_eps
from advslam.attacks.noise import frame_noise
from advslam.attacks.registry import get_method, make_attack
from advslam.attacks.seeds import frame_seed, target_label
from advslam.errors import AttackError
from advslam.core.paths import cache_dir
from advslam.core.provenance import frame_sha256, sha256_json, umask_mode

logger = logging.getLogger(__name__)

#: Bump when a change to the attacks or the storage format changes what an entry holds.
#: 2: PGD's random start drawn as uniform_(-eps, eps) (torchattacks' arithmetic).
#: 3: XFeat's surrogate in channels-last (the same gradients to float rounding, not to the bit).
CODE_VERSION = 3


def frame_generator(seed: int, frame_index: int) -> torch.Generator:
    """The torch generator for a frame's random start / input diversity."""
    return torch.Generator().manual_seed(frame_seed(seed, frame_index))


@dataclass
class _Request:
    """One frame's entry: what to compute and the key it is stored under."""

    rgb: np.ndarray
    frame_index: int
    sha: str
    method: str
    eps: float
    target: int | None
    seed: int | None  #: generator seed for stochastic attacks, else None
    attack_params: dict
    key: str = ""
    path: Path = field(default_factory=Path)


class PerturbationBank:
    """Cached surrogate perturbations for one surrogate.

    ``stats`` counts ``gradients`` (per-image gradient evaluations), ``hits``, ``computed`` entries and
    ``corrupt`` entries found and replaced.
    """

    def __init__(self, surrogate: torch.nn.Module, cache_root: str | Path | None = None,
                 device: str | torch.device = "cpu", batch_size: int = 4):
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise AttackError(f"batch_size={batch_size!r} must be an integer >= 1")
        if str(device).startswith("cuda") and not torch.cuda.is_available():
            raise AttackError(f"device={device!r} requested but torch sees no CUDA device; use device='cpu'")
        self.surrogate = surrogate.to(device).eval()
        self.device = torch.device(device)
        self.batch_size = batch_size
        self.surrogate_key = surrogate.cache_key()
        root = Path(cache_root) if cache_root is not None else cache_dir() / "bank"
        self.root = root / self.surrogate_key[:24]
        self.stats: Counter = Counter(gradients=0, hits=0, computed=0, corrupt=0, gradient_s=0.0)

    # ---- public API --------------------------------------------------------------------------------

    def perturbation(self, rgb_uint8: np.ndarray, method: str, eps: float, *, targeted: bool = False,
                     frame_index: int = 0, seed: int = 0, **options) -> np.ndarray:
        """The perturbation delta (float32 HxWx3, in [-eps, eps]) for one frame, from the bank or computed.

        ``method`` is a name of :mod:`advslam.attacks.registry`; ``options`` are that method's options
        (``steps``, ``alpha``, ``random_start``, ``decay``, ...; for noise ``block`` and ``channels``), ``None``
        or left out meaning the method's default. ``seed`` and ``frame_index`` seed everything random: the
        targeted attack's label (``target_label(classes, seed, frame_index)``), random starts, input
        diversity and noise.
        """
        eps = check_eps(eps)
        if not get_method(method).surrogate:
            return self._noise(rgb_uint8, method, eps, frame_index, seed, options)
        return self.entry(rgb_uint8, method, eps, targeted=targeted, frame_index=frame_index, seed=seed,
                          **options)[0]

    def entry(self, rgb_uint8: np.ndarray, method: str, eps: float, *, targeted: bool = False,
              frame_index: int = 0, seed: int = 0, init: tuple[np.ndarray, str] | None = None,
              **options) -> tuple[np.ndarray, str]:
        """:meth:`perturbation` of a gradient method, and the key of its entry. ``init = (delta, key)``
        starts an iterative attack from another entry's perturbation (PGD's warm start: the previous attacked
        frame's); that entry's key is part of this one's, so a warm-started chain is reused only when every
        frame before it was the same."""
        eps = check_eps(eps)
        (req,) = self._requests([(frame_index, rgb_uint8)], method, eps, targeted=targeted, seed=seed,
                                options=options, init_key=None if init is None else init[1])
        payload = self._load(req)
        if payload is None:
            payload = self._compute([req], options, init=None if init is None else init[0])[0]
        return self._delta(req, payload), req.key

    @staticmethod
    def surrogate_free(rgb_uint8: np.ndarray, method: str, eps: float, *, targeted: bool = False,
                       frame_index: int = 0, seed: int = 0, **options) -> np.ndarray:
        """:meth:`perturbation` for a method without a surrogate (noise), callable without a bank."""
        if get_method(method).surrogate:
            raise AttackError(f"{method} needs a surrogate: use PerturbationBank(surrogate).perturbation")
        if targeted:
            raise AttackError(f"{method} cannot be targeted")
        return PerturbationBank._noise(rgb_uint8, method, check_eps(eps), frame_index, seed, options)

    @staticmethod
    def _noise(rgb: np.ndarray, method: str, eps: float, frame_index: int, seed: int, options: dict):
        allowed = get_method(method).options
        unknown = set(options) - set(allowed)
        if unknown:
            raise AttackError(f"{method} takes the options {', '.join(allowed)}, not {sorted(unknown)}")
        given = {k: v for k, v in options.items() if v is not None}
        if method == "noise":
            return frame_noise(rgb.shape, eps, seed=seed, frame_index=frame_index, **given)
        return get_method(method).load()(eps, **given)(rgb, frame_seed(seed, frame_index))

    def build(self, frames: Iterable, method: str, eps_list: Iterable[float], *, targeted: bool = False,
              seed: int = 0, progress: bool = True, **options) -> dict:
        """Fill the bank for every frame (uint8 RGB arrays or ``Frame`` objects) and budget; returns stats.

        FGSM needs one gradient per frame whatever the budgets; iterative attacks one entry per budget.
        Frames are batched (``batch_size``, consecutive frames of equal size); each finished batch is on
        disk before the next starts, so an interrupted build resumes where it stopped.
        """
        eps_list = [check_eps(e) for e in eps_list]
        if not eps_list:
            raise AttackError("eps_list is empty; give at least one budget")
        if not get_method(method).surrogate:
            raise AttackError(f"{method} needs no bank: it is generated on the fly by perturbation()")
        before = Counter(self.stats)
        budgets = eps_list[:1] if method == "fgsm" else eps_list
        kw = dict(targeted=targeted, seed=seed, options=options)
        n_frames = 0
        bar = None
        if progress:
            from tqdm import tqdm

            total = len(frames) * len(budgets) if hasattr(frames, "__len__") else None
            bar = tqdm(total=total, desc=f"bank {method} {self.surrogate.spec}", unit="entry")
        # Frames stream through (a long sequence does not fit in memory); one pending batch per budget.
        pending: dict[float, list[_Request]] = {eps: [] for eps in budgets}

        def flush(eps: float) -> None:
            if pending[eps]:
                self._compute(pending[eps], options)
                if bar is not None:
                    bar.update(len(pending[eps]))
                pending[eps] = []

        try:
            for item in _indexed_frames(frames):
                n_frames += 1
                for eps in budgets:
                    (req,) = self._requests([item], method, eps, **kw)
                    if self._load(req) is not None:
                        if bar is not None:
                            bar.update(1)
                        continue
                    batch = pending[eps]
                    if batch and batch[0].rgb.shape != req.rgb.shape:
                        flush(eps)
                    pending[eps].append(req)
                    if len(pending[eps]) == self.batch_size:
                        flush(eps)
            for eps in budgets:
                flush(eps)
        finally:
            if bar is not None:
                bar.close()
        out = {k: self.stats[k] - before[k] for k in ("gradients", "hits", "computed", "corrupt")}
        out.update(frames=n_frames, entries=n_frames * len(budgets), method=method, eps=eps_list,
                   surrogate=self.surrogate.spec, root=str(self.root))
        return out

    # ---- keys and storage --------------------------------------------------------------------------

    def _requests(self, items: list[tuple[int, np.ndarray]], method: str, eps: float, *, targeted, seed,
                  options, init_key: str | None = None) -> list[_Request]:
        # Build the attack once to validate and resolve defaults (e.g. alpha) into the key.
        attack = make_attack(self.surrogate, method, eps, **options)
        params = {"method": method, **attack.params()}
        if method == "fgsm":
            params.pop("eps")  # sign(grad) serves every budget
        num_classes = getattr(self.surrogate, "num_classes", None)
        if targeted and num_classes is None:
            raise AttackError(f"targeted attacks need a classifier surrogate; {self.surrogate.spec} has no classes")
        reqs = []
        for frame_index, rgb in items:
            if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
                raise AttackError(f"frame {frame_index}: expected uint8 HxWx3 RGB, got "
                                  f"{getattr(rgb, 'dtype', type(rgb))} {getattr(rgb, 'shape', '')}")
            target = target_label(num_classes, seed, frame_index) if targeted else None
            rseed = int(seed) if attack.stochastic else None
            sha = frame_sha256(rgb)
            req = _Request(rgb, int(frame_index), sha, method, eps, target, rseed, params)
            # The generator is seeded by (seed, frame index): both are in the key when they matter.
            entry = {"code": CODE_VERSION, "surrogate": self.surrogate_key, "frame": sha, "attack": params,
                     "target": target, "seed": None if rseed is None else [rseed, int(frame_index)]}
            if init_key is not None:
                entry["init"] = init_key
            req.key = sha256_json(entry)
            req.path = self.root / f"{sha[:24]}-{method}-{req.key[:16]}.npz"
            reqs.append(req)
        return reqs

    def _load(self, req: _Request) -> dict | None:
        """The verified payload of an entry, or None (missing, or corrupt: logged and deleted)."""
        if not req.path.is_file():
            return None
        try:
            with np.load(req.path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                payload = {k: z[k] for k in z.files if k != "meta"}
            problem = _verify(meta, payload, req)
        except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError, json.JSONDecodeError) as exc:
            problem = f"unreadable ({type(exc).__name__}: {exc})"
        if problem:
            logger.warning("bank entry %s is corrupt (%s); recomputing it", req.path, problem)
            self.stats["corrupt"] += 1
            req.path.unlink(missing_ok=True)
            return None
        self.stats["hits"] += 1
        return payload

    def _store(self, req: _Request, payload: dict) -> None:
        meta = {"key": req.key, "code": CODE_VERSION, "surrogate": self.surrogate.spec, "frame": req.sha,
                "frame_index": req.frame_index, "attack": req.attack_params, "target": req.target,
                "shape": list(req.rgb.shape), "checksum": _checksum(payload)}
        req.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=req.path.parent, prefix=f".{req.path.name}.", suffix=".tmp")
        umask_mode(tmp)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, meta=np.array(json.dumps(meta)), **payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, req.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    # ---- computing ---------------------------------------------------------------------------------

    def _compute(self, reqs: list[_Request], options: dict, init: np.ndarray | None = None) -> list[dict]:
        """Run one batch through the surrogate, store every entry, return the payloads (``init``: the start
        of a one-frame batch, HxWx3)."""
        t0 = time.perf_counter()
        r0 = reqs[0]
        attack = make_attack(self.surrogate, r0.method, r0.eps, **options)
        x = to_tensor(np.stack([r.rgb for r in reqs]), self.device)
        target = None
        if r0.target is not None:
            target = torch.tensor([r.target for r in reqs], dtype=torch.long, device=self.device)
        if r0.method == "fgsm":
            sign = attack.gradient_sign(x, target).permute(0, 2, 3, 1).cpu().numpy()
            payloads = [_pack_sign(s) for s in sign]
        else:
            gens = [frame_generator(r.seed, r.frame_index) for r in reqs] if r0.seed is not None else None
            start = None if init is None else torch.from_numpy(np.ascontiguousarray(init)).to(x).permute(2, 0, 1)[None]
            delta = attack.perturbation(x, target, gens, start).permute(0, 2, 3, 1).cpu().numpy()
            payloads = [{"delta16": d.astype(np.float16)} for d in delta]
        # an adaptive surrogate averages each gradient over its EOT draws: each draw is a forward + backward
        self.stats["gradients"] += attack.n_gradients * getattr(self.surrogate, "eot", 1)
        self.stats["gradient_s"] += time.perf_counter() - t0
        for req, payload in zip(reqs, payloads):
            self._store(req, payload)
            self.stats["computed"] += 1
        logger.debug("computed %d %s entries (%d gradients)", len(reqs), r0.method, attack.n_gradients)
        return payloads

    @staticmethod
    def _delta(req: _Request, payload: dict) -> np.ndarray:
        if req.method == "fgsm":
            return _unpack_sign(payload, req.rgb.shape).astype(np.float32) * np.float32(req.eps)
        return np.clip(payload["delta16"].astype(np.float32), -req.eps, req.eps)


def _indexed_frames(frames: Iterable) -> Iterator[tuple[int, np.ndarray]]:
    for i, f in enumerate(frames):
        if hasattr(f, "rgb"):  # advslam.data.tum.Frame
            yield int(f.index), f.rgb
        else:
            yield i, f


def _pack_sign(sign: np.ndarray) -> dict:
    return {"pos": np.packbits(sign > 0), "neg": np.packbits(sign < 0)}


def _unpack_sign(payload: dict, shape: tuple) -> np.ndarray:
    n = int(np.prod(shape))
    pos = np.unpackbits(payload["pos"], count=n).astype(np.int8)
    neg = np.unpackbits(payload["neg"], count=n).astype(np.int8)
    return (pos - neg).reshape(shape)


def _checksum(payload: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(payload):
        a = np.ascontiguousarray(payload[k])
        h.update(f"{k}{a.dtype}{a.shape}".encode())
        h.update(a.data)
    return h.hexdigest()


def _verify(meta: dict, payload: dict, req: _Request) -> str:
    """Why an entry cannot be used, or '' when it can."""
    if meta.get("key") != req.key:
        return f"key {meta.get('key')!r} is not the expected {req.key}"
    if meta.get("checksum") != _checksum(payload):
        return "payload checksum mismatch"
    shape = tuple(req.rgb.shape)
    if req.method == "fgsm":
        nbytes = -(-int(np.prod(shape)) // 8)
        if set(payload) != {"pos", "neg"} or any(payload[k].shape != (nbytes,) for k in payload):
            return f"sign planes do not match a {shape} frame"
        if np.any(payload["pos"] & payload["neg"]):
            return "a pixel is both positive and negative"
    else:
        if set(payload) != {"delta16"} or payload["delta16"].shape != shape:
            return f"delta of shape {payload.get('delta16', np.empty(0)).shape} for a {shape} frame"
        if not np.all(np.isfinite(payload["delta16"])):
            return "non-finite delta"
    return ""
