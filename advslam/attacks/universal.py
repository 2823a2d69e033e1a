"""A universal perturbation: one delta, learned once on frames of one sequence, added unchanged to every frame of
another (issue 31 §3). It is the attack a printed poster, a film on the lens or a projector could carry
(Moosavi-Dezfooli et al., CVPR 2017, "Universal adversarial perturbations"; learned here by projected sign-gradient
ascent on minibatches of frames, the stochastic form Shafahi et al., AAAI 2020, use).

Threat model: the attacker holds a surrogate network (the target front end's own for the *white-box universal*, the
physical attacker's upper bound; another feature network for the black box) and frames of some scene, not the frames
attacked; at attack time nothing is computed: every frame gets the same delta.

:func:`learn` starts from U(-eps, eps) (seeded) and takes ``steps`` steps

    delta <- clip(delta + alpha * sign(sum_{i in B} d/d delta L(clip(x_i + delta, 0, 1), ctx_i)), -eps, eps)

over minibatches B of ``batch`` training frames, drawn without replacement and reshuffled per epoch (seeded), where
``L`` is the surrogate's ascended loss and ``ctx_i = surrogate.prepare(x_i)`` its clean context, made once per frame.
:func:`save` writes ``delta`` (float16) with what it was learned from and a sha256 of the payload, atomically;
:func:`load` verifies both. The ``universal`` method (:class:`FixedPerturbation`) adds the stored delta to a frame.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from advslam.attacks.checks import check_eps, check_steps
from advslam.errors import AttackError

logger = logging.getLogger(__name__)

#: Bump when :func:`learn` or the file format changes what a stored delta is.
UNIVERSAL_VERSION = 1
#: float16 storage rounds a delta of |delta| <= eps by at most this much (eps <= 0.3: half a ulp at 0.3 is 1.2e-4).
STORAGE_TOL = 2e-4


@dataclass
class Universal:
    """A learned universal perturbation: ``delta`` float32 (H, W, 3) in [-eps, eps] and what it was learned from."""

    delta: np.ndarray
    eps: float
    meta: dict = field(default_factory=dict)


def _payload_sha(delta16: np.ndarray, meta: dict) -> str:
    import hashlib

    h = hashlib.sha256(np.ascontiguousarray(delta16).tobytes())
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def learn(frames: Sequence[np.ndarray], surrogate, eps: float, *, steps: int = 40, batch: int = 4,
          alpha: float | None = None, seed: int = 0, device: str = "cpu",
          progress: Callable[[int, float], None] | None = None) -> Universal:
    """A universal delta for uint8 RGB ``frames`` (all of one size) by minibatch sign-gradient ascent on
    ``surrogate``'s loss (see the module docstring). ``alpha`` defaults to 2.5 eps / steps * (frames / batch),
    capped at eps / 4: each frame's contribution sees the step budget a per-frame PGD would (Madry et al.'s 2.5 eps /
    steps), without one minibatch undoing the last. ``progress(step, mean loss)`` is called after each step."""
    import torch

    from advslam.attacks.base import to_tensor

    eps = check_eps(eps)
    steps = check_steps(steps)
    if not len(frames):
        raise AttackError("a universal perturbation needs training frames; got none")
    shapes = {np.asarray(f).shape for f in frames}
    if len(shapes) != 1:
        raise AttackError(f"training frames differ in size {sorted(shapes)}: one delta fits one frame size")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise AttackError(f"batch={batch!r}: give a whole number of frames per step >= 1")
    batch = min(batch, len(frames))
    if alpha is None:
        alpha = min(2.5 * eps / steps * (len(frames) / batch), eps / 4)
    if not alpha > 0:
        raise AttackError(f"alpha={alpha!r} must be > 0")
    xs = [to_tensor(f, device) for f in frames]
    with torch.no_grad():
        ctxs = [surrogate.prepare(x) for x in xs]
    g = torch.Generator().manual_seed(seed)
    delta = (torch.rand(xs[0].shape[1:], generator=g) * 2 - 1).mul_(eps).to(device)
    order: list[int] = []
    for step in range(steps):
        if len(order) < batch:  # a new epoch: its frames first that the batch does not hold yet (no repeats)
            perm = torch.randperm(len(xs), generator=g).tolist()
            order += [i for i in perm if i not in order] + [i for i in perm if i in order]
        picks, order = order[:batch], order[batch:]
        d = delta.clone().requires_grad_(True)
        grad = torch.zeros_like(delta)
        total = 0.0
        with torch.enable_grad():
            for i in picks:  # one frame at a time: each keeps its own clean context, memory stays one frame's
                loss = surrogate.loss((xs[i] + d).clamp(0, 1), ctxs[i]).sum()
                (gi,) = torch.autograd.grad(loss, d)
                grad += gi
                total += float(loss.detach())
        delta = (delta + alpha * grad.sign()).clamp_(-eps, eps)
        if progress is not None:
            progress(step, total / len(picks))
    meta = {"version": UNIVERSAL_VERSION, "surrogate": getattr(surrogate, "spec", "?"),
            "surrogate_key": surrogate.cache_key() if hasattr(surrogate, "cache_key") else None,
            "eps": eps, "steps": steps, "batch": batch, "alpha": float(alpha), "seed": seed,
            "frames": len(frames), "shape": list(xs[0].shape[1:])}
    return Universal(delta.permute(1, 2, 0).detach().cpu().numpy().astype(np.float32), eps, meta)


def save(u: Universal, path: str | Path, **provenance) -> Path:
    """Write ``u`` to ``path`` (.npz) atomically; ``provenance`` (e.g. the training frames' sha256) joins its meta."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {**u.meta, **provenance, "eps": u.eps}
    delta16 = np.clip(u.delta, -u.eps, u.eps).astype(np.float16)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".npz.partial")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, delta=delta16, meta=json.dumps(meta, sort_keys=True),
                     sha256=_payload_sha(delta16, meta))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


@lru_cache(maxsize=8)
def _load(path: str, size: int, mtime_ns: int, inode: int, ctime_ns: int) -> Universal:
    try:
        with np.load(path, allow_pickle=False) as z:
            delta16, meta, sha = z["delta"], json.loads(str(z["meta"])), str(z["sha256"])
    except (OSError, KeyError, ValueError) as exc:
        raise AttackError(f"{path}: not a universal perturbation file ({exc}); learn one with "
                          "advslam.attacks.universal.learn and save") from None
    if _payload_sha(delta16, meta) != sha:
        raise AttackError(f"{path}: its payload does not match its sha256 (a damaged file); learn it again")
    if meta.get("version") != UNIVERSAL_VERSION:
        raise AttackError(f"{path}: learned by universal version {meta.get('version')}, this code reads "
                          f"{UNIVERSAL_VERSION}; learn it again")
    if delta16.ndim != 3 or delta16.shape[2] != 3:
        raise AttackError(f"{path}: delta of shape {delta16.shape}, expected (H, W, 3)")
    return Universal(delta16.astype(np.float32), float(meta["eps"]), {**meta, "sha256": sha})


def load(path: str | Path) -> Universal:
    """The universal perturbation stored at ``path`` (verified; memoised by path, size and mtime)."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise AttackError(f"universal perturbation file {str(path)!r} not found; learn one first "
                          "(advslam.study.blackbox.universal_file)")
    st = p.stat()  # os.replace gives a rewritten file a new inode: a same-size rewrite within a tick is seen
    return _load(str(p.resolve()), st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns)


class FixedPerturbation:
    """The ``universal`` method: the same stored delta for every frame (callable like the noise control:
    ``FixedPerturbation(eps, perturbation=PATH)(rgb, seed) -> delta``; the seed is unused, nothing is drawn)."""

    def __init__(self, eps: float, perturbation: str | None = None):
        self.eps = check_eps(eps)
        if not perturbation:
            raise AttackError("the universal method adds a stored delta: give perturbation=PATH (a file saved by "
                              "advslam.attacks.universal.save)")
        self.path = str(perturbation)
        self.u = load(perturbation)
        if self.u.eps > self.eps + 1e-9 or float(np.abs(self.u.delta).max()) > self.eps + STORAGE_TOL:
            raise AttackError(f"{self.path}: learned at eps {self.u.eps:g}, larger than the run's eps {self.eps:g}; "
                              "give the run its eps")

    def params(self) -> dict:
        return {"eps": self.eps, "perturbation": self.u.meta["sha256"]}

    def __call__(self, rgb: np.ndarray, seed: int = 0) -> np.ndarray:
        if rgb.shape != self.u.delta.shape:
            raise AttackError(f"{self.path}: a delta of shape {self.u.delta.shape} for frames of shape {rgb.shape}; "
                              "learn it on frames of this size")
        return np.clip(self.u.delta, -self.eps, self.eps)
