"""What a defense is: a transform of the SLAM's 8-bit RGB input, and its differentiable stand-in for attackers.

A :class:`Defense` has two faces. :meth:`Defense.apply` is the defense itself, on a uint8 HxWx3 frame, through a
maintained library (OpenCV, Pillow): what the SLAM sees. :meth:`Defense.forward` is what an *adaptive* attacker
differentiates through (Athalye, Carlini and Wagner, ICML 2018): the exact operation where it is differentiable
(a Gaussian blur, a resize), else BPDA's straight-through estimator, the true output in the forward pass and the
identity in the backward one (JPEG, a median, bit-depth reduction). A randomised defense draws from the
``numpy`` generator it is given: the SLAM's per frame, the attacker's own for each expectation-over-
transformation (EOT) sample.

A :class:`Pipeline` is several defenses in order (``jpeg:75+median:3``), itself a defense.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch is imported where an attacker differentiates, not by the SLAM's input stage
    import torch


#: Defense name -> class, in registration (help) order: each class registers itself with :func:`register`.
DEFENSES: dict[str, type["Defense"]] = {}


def register(cls: type["Defense"]) -> type["Defense"]:
    """Class decorator: make ``cls`` the defense called ``cls.name``."""
    if cls.name in DEFENSES:
        raise RuntimeError(f"defense {cls.name!r} registered twice")
    DEFENSES[cls.name] = cls
    return cls


class Defense:
    """Base class: a named, parameterised input transform (see the module docstring)."""

    #: the spec's head, e.g. ``jpeg``
    name = "base"
    #: the parameter after the colon: its meaning, for help and errors
    param_help = ""
    #: whether :meth:`apply` draws random numbers (then an adaptive attacker needs EOT)
    randomized = False

    def __init__(self, value: float):
        self.value = value

    @property
    def spec(self) -> str:
        return f"{self.name}:{self.value:g}"

    def apply(self, rgb: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The defended frame, uint8 HxWx3."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor, rng: np.random.Generator | None = None) -> torch.Tensor:
        """What an adaptive attacker differentiates, on (N, 3, H, W) in [0, 1]: BPDA's straight-through estimate
        (the true defense forward, the identity backward) unless a subclass has the exact operation."""
        return x + (self._apply_tensor(x, rng) - x).detach()

    def _apply_tensor(self, x: torch.Tensor, rng: np.random.Generator | None) -> torch.Tensor:
        # :meth:`apply` on each image of the batch, quantised to 8 bits as the camera's frames are
        import torch

        imgs = (x.detach().clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
        out = np.stack([self.apply(np.ascontiguousarray(im), rng) for im in imgs])
        return torch.from_numpy(out).to(x.device).permute(0, 3, 1, 2).to(x.dtype) / 255.0

    def __repr__(self) -> str:
        return f"Defense({self.spec})"


@dataclass(frozen=True)
class Pipeline:
    """Defenses applied in order; the spec joins theirs with ``+``."""

    stages: tuple[Defense, ...]

    @property
    def spec(self) -> str:
        return "+".join(d.spec for d in self.stages)

    @property
    def randomized(self) -> bool:
        return any(d.randomized for d in self.stages)

    def apply(self, rgb: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        for d in self.stages:
            rgb = d.apply(rgb, rng)
        return rgb

    def forward(self, x: torch.Tensor, rng: np.random.Generator | None = None) -> torch.Tensor:
        for d in self.stages:
            x = d.forward(x, rng)
        return x
