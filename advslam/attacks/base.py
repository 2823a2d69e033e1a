"""The attack base class and the conversions every attack shares.

Attacks follow torchattacks' shape: an object built from a model and its parameters, called on a batch of
RGB images in [0, 1] (N, 3, H, W), returning the adversarial batch. Unlike torchattacks they do not assume a
classifier: they ascend ``surrogate.loss(x, ctx)`` with ``ctx = surrogate.prepare(x_clean, target)``, so the
same code drives classifier and local-feature surrogates.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import torch

from advslam.errors import AttackError

logger = logging.getLogger(__name__)

from advslam.attacks import STUDY_EPS  # noqa: F401  (re-exported: the attacks' natural home for it)
from advslam.attacks.checks import check_alpha, check_eps, check_steps  # noqa: F401  (re-exported)


def to_tensor(images: np.ndarray | Sequence[np.ndarray], device: str | torch.device = "cpu") -> torch.Tensor:
    """uint8 HxWx3 RGB (one, a list of them, or NxHxWx3) -> float (N, 3, H, W) in [0, 1]."""
    arr = np.asarray(images) if not isinstance(images, np.ndarray) else images
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise AttackError(f"expected RGB images of shape (H, W, 3) or (N, H, W, 3), got {arr.shape}")
    if arr.dtype != np.uint8:
        raise AttackError(f"expected uint8 RGB camera frames, got dtype {arr.dtype}")
    return torch.from_numpy(np.ascontiguousarray(arr)).to(device).permute(0, 3, 1, 2).float().div_(255.0)


def to_numpy_hwc(x: torch.Tensor) -> np.ndarray:
    """(N, 3, H, W) tensor -> float32 (N, H, W, 3) array."""
    return x.detach().permute(0, 2, 3, 1).float().cpu().numpy()


class Attack:
    """Base class: holds the surrogate, counts gradient evaluations, and computes input gradients.

    ``n_gradients`` counts per-image gradient evaluations (a batch of N is N), the unit the bank reports.
    """

    #: Whether the attack draws random numbers (random start, input diversity); seeds then matter.
    stochastic = False
    #: Whether the attack can start from a given perturbation (``init``) instead of the clean image.
    warm_startable = False

    def __init__(self, surrogate: torch.nn.Module, eps: float):
        self.surrogate = surrogate
        self.eps = check_eps(eps)
        self.n_gradients = 0

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v}" for k, v in self.params().items())
        return f"{type(self).__name__}({getattr(self.surrogate, 'spec', '?')}, {params})"

    def params(self) -> dict:
        """The parameters that determine the output (part of cache keys)."""
        return {"eps": self.eps}

    def _check_input(self, x: torch.Tensor) -> None:
        if x.ndim != 4 or x.shape[1] != 3:
            raise AttackError(f"attacks take RGB batches (N, 3, H, W), got shape {tuple(x.shape)}")
        if x.min() < 0 or x.max() > 1:
            raise AttackError(f"attack inputs must be in [0, 1], got [{x.min().item():.3g}, {x.max().item():.3g}]")

    def gradient(self, x: torch.Tensor, ctx: object) -> torch.Tensor:
        """d loss / d x for each image of the batch (the per-sample losses are summed: batch items are
        independent in eval mode, so this is every image's own gradient)."""
        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            loss = self.surrogate.loss(x, ctx)
            (grad,) = torch.autograd.grad(loss.sum(), x)
        self.n_gradients += x.shape[0]
        return grad.detach()

    def forward(self, x: torch.Tensor, target: torch.Tensor | None = None,
                generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, x: torch.Tensor, target: torch.Tensor | None = None,
                 generator: torch.Generator | None = None, init: torch.Tensor | None = None) -> torch.Tensor:
        """The adversarial batch (float, in [0, 1], within ``eps`` of ``x``). ``init``: a perturbation to
        start from (iterative attacks only: :attr:`warm_startable`), e.g. the previous frame's."""
        self._check_input(x)
        if init is None:
            return self.forward(x.detach(), target, generator)
        if not self.warm_startable:
            raise AttackError(f"{type(self).__name__} takes one step from the clean image: it has no start to warm")
        if init.shape != x.shape:
            raise AttackError(f"a start of shape {tuple(init.shape)} for images of shape {tuple(x.shape)}")
        return self.forward(x.detach(), target, generator, init=init.detach())

    def perturbation(self, x: torch.Tensor, target: torch.Tensor | None = None,
                     generator: torch.Generator | None = None, init: torch.Tensor | None = None) -> torch.Tensor:
        """``attack(x) - x``: the perturbation, in [-eps, eps]."""
        return self(x, target, generator, init) - x
