"""Iterative L-infinity attacks: PGD (Madry et al., 2018) and the transfer-boosting MI-FGSM (Dong et al., 2018),
DI-FGSM (Xie et al., 2019) and TI-FGSM (Dong et al., 2019).

All take ``steps`` signed-gradient steps of size ``alpha`` and project after each onto the eps-ball around the
clean image and onto [0, 1]. Random numbers (random start, input diversity) come from the ``generator`` passed
to the call, so a bank entry is reproducible from its key.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
import torch.nn.functional as F

from advslam.attacks.base import Attack, check_alpha, check_steps
from advslam.errors import AttackError

logger = logging.getLogger(__name__)

#: One generator for the batch, or one per image (the bank's choice: an image's result then does not depend
#: on which images share its batch).
Generators = torch.Generator | list[torch.Generator] | tuple[torch.Generator, ...] | None


def _per_sample(x: torch.Tensor, generator: Generators) -> list[tuple[int, torch.Generator | None]]:
    if isinstance(generator, (list, tuple)):
        if len(generator) != x.shape[0]:
            raise AttackError(f"{len(generator)} generators for a batch of {x.shape[0]} images")
        return [(1, g) for g in generator]
    return [(x.shape[0], generator)]


class PGD(Attack):
    """Projected gradient descent on the L-infinity ball, optionally from a uniform random start."""

    warm_startable = True

    def __init__(self, surrogate: torch.nn.Module, eps: float, alpha: float | None = None, steps: int = 10,
                 random_start: bool = False, warm_start: bool = False):
        super().__init__(surrogate, eps)
        self.steps = check_steps(steps)
        # Default step eps / 4 (torchattacks' 2/255 at 8/255; Madry et al.'s 2.5 eps / steps at 10 steps): a walk
        # of a few steps can cross the ball. The one place this default lives (see attacks.registry).
        self.alpha = check_alpha(alpha if alpha is not None else self.eps / 4)
        self.random_start = bool(random_start)
        self.stochastic = self.random_start
        # Warm start (the perturber's: each frame starts from the previous attacked frame's perturbation, the
        # first from the random or clean start). Here only a flag in the key: the start arrives as ``init``.
        self.warm_start = bool(warm_start)

    def params(self) -> dict:
        out = {"eps": self.eps, "alpha": self.alpha, "steps": self.steps, "random_start": self.random_start}
        if self.warm_start:  # only when set: every cold entry keeps the key it had
            out["warm_start"] = True
        return out

    def _start(self, x: torch.Tensor, generator: Generators) -> torch.Tensor:
        if not self.random_start:
            return x.clone()
        # uniform_(-eps, eps) as torchattacks and CleverHans draw it, so a seeded start is theirs to the bit.
        # (empty_like keeps x's memory layout, which decides the order the numbers are drawn in)
        parts, i = [], 0
        for n, g in _per_sample(x, generator):
            parts.append(torch.empty_like(x[i:i + n], device="cpu").uniform_(-self.eps, self.eps, generator=g))
            i += n
        return (x + torch.cat(parts).to(x.device)).clamp_(0, 1)

    def _project(self, x_adv: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return (x + (x_adv - x).clamp_(-self.eps, self.eps)).clamp_(0, 1)

    def _step_direction(self, grad: torch.Tensor, state: dict) -> torch.Tensor:
        return grad

    def _loss_input(self, x_adv: torch.Tensor, generator: Generators) -> torch.Tensor:
        return x_adv

    def forward(self, x: torch.Tensor, target: torch.Tensor | None = None,
                generator: Generators = None, init: torch.Tensor | None = None) -> torch.Tensor:
        ctx = self.surrogate.prepare(x, target)
        x_adv = self._start(x, generator) if init is None else self._project(x + init, x)
        state: dict = {}
        for _ in range(self.steps):
            grad = self._gradient_at(x_adv, ctx, generator)
            x_adv = self._project(x_adv + self.alpha * self._step_direction(grad, state).sign(), x)
        return x_adv

    def _gradient_at(self, x_adv: torch.Tensor, ctx: object, generator: Generators) -> torch.Tensor:
        x_adv = x_adv.detach().requires_grad_(True)
        with torch.enable_grad():
            loss = self.surrogate.loss(self._loss_input(x_adv, generator), ctx)
            (grad,) = torch.autograd.grad(loss.sum(), x_adv)
        self.n_gradients += x_adv.shape[0]
        return grad


class MIFGSM(PGD):
    """Momentum iterative FGSM: accumulate L1-normalized gradients with ``decay``; steps of eps/steps."""

    def __init__(self, surrogate: torch.nn.Module, eps: float, alpha: float | None = None, steps: int = 10,
                 decay: float = 1.0, random_start: bool = False):
        super().__init__(surrogate, eps, alpha if alpha is not None else eps / check_steps(steps), steps,
                         random_start)
        if not decay >= 0:
            raise AttackError(f"decay={decay!r} must be >= 0 (1.0 in Dong et al.)")
        self.decay = float(decay)

    def params(self) -> dict:
        return {**super().params(), "decay": self.decay}

    def _step_direction(self, grad: torch.Tensor, state: dict) -> torch.Tensor:
        l1 = grad.abs().mean(dim=(1, 2, 3), keepdim=True).clamp_min(1e-20)
        g = grad / l1 + self.decay * state.get("momentum", 0.0)
        state["momentum"] = g
        return g


class DIFGSM(MIFGSM):
    """Diverse-inputs (M-)I-FGSM: with probability ``diversity_prob`` the loss sees the image shrunk by a
    random factor in [resize_rate, 1] and zero-padded back at a random offset (our surrogates take any size,
    so the image keeps its size instead of growing as in the 299 -> 330 original). ``decay=0`` is DI-FGSM,
    ``decay>0`` M-DI2-FGSM."""

    def __init__(self, surrogate: torch.nn.Module, eps: float, alpha: float | None = None, steps: int = 10,
                 decay: float = 0.0, resize_rate: float = 0.9, diversity_prob: float = 0.5,
                 random_start: bool = False):
        super().__init__(surrogate, eps, alpha, steps, decay, random_start)
        if not 0 < resize_rate <= 1:
            raise AttackError(f"resize_rate={resize_rate!r} must be in (0, 1]")
        if not 0 <= diversity_prob <= 1:
            raise AttackError(f"diversity_prob={diversity_prob!r} must be in [0, 1]")
        self.resize_rate, self.diversity_prob = float(resize_rate), float(diversity_prob)
        self.stochastic = True

    def params(self) -> dict:
        return {**super().params(), "resize_rate": self.resize_rate, "diversity_prob": self.diversity_prob}

    def _loss_input(self, x_adv: torch.Tensor, generator: Generators) -> torch.Tensor:
        if isinstance(generator, (list, tuple)):
            return torch.cat([self._diverse(x_adv[i:i + 1], g) for i, g in enumerate(generator)])
        return self._diverse(x_adv, generator)

    def _diverse(self, x_adv: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        u = torch.rand(4, generator=generator).tolist()
        if u[0] >= self.diversity_prob:
            return x_adv
        h, w = x_adv.shape[-2:]
        s = self.resize_rate + (1 - self.resize_rate) * u[1]
        nh, nw = max(1, round(h * s)), max(1, round(w * s))
        top, left = int(u[2] * (h - nh + 1)), int(u[3] * (w - nw + 1))
        small = F.interpolate(x_adv, size=(nh, nw), mode="bilinear", align_corners=False)
        return F.pad(small, (left, w - nw - left, top, h - nh - top), value=0.0)


def gaussian_kernel(length: int = 15, nsig: float = 3.0) -> torch.Tensor:
    """The TI-FGSM smoothing kernel: an outer product of normal densities on [-nsig, nsig], summing to 1."""
    from scipy.stats import norm

    k1 = norm.pdf(np.linspace(-nsig, nsig, length))
    k2 = np.outer(k1, k1)
    return torch.from_numpy((k2 / k2.sum()).astype(np.float32))


class TIFGSM(DIFGSM):
    """Translation-invariant (D)I-FGSM (Dong et al., 2019): the gradient is smoothed by a Gaussian kernel before
    each step, so the perturbation fools the surrogate at every small shift of the image, which is what
    transfers to other networks. Defaults as in the paper (15x15 kernel, 3 sigma) and torchattacks (input
    diversity 0.5, no momentum)."""

    def __init__(self, surrogate: torch.nn.Module, eps: float, alpha: float | None = None, steps: int = 10,
                 decay: float = 0.0, resize_rate: float = 0.9, diversity_prob: float = 0.5,
                 kernel_size: int = 15, nsig: float = 3.0, random_start: bool = False):
        super().__init__(surrogate, eps, alpha, steps, decay, resize_rate, diversity_prob, random_start)
        if isinstance(kernel_size, bool) or not isinstance(kernel_size, int) or kernel_size < 1 or kernel_size % 2 == 0:
            raise AttackError(f"kernel_size={kernel_size!r} must be an odd whole number (15 in Dong et al.)")
        if not nsig > 0:
            raise AttackError(f"nsig={nsig!r} must be > 0 (3 in Dong et al.)")
        self.kernel_size, self.nsig = kernel_size, float(nsig)
        self._kernel = gaussian_kernel(kernel_size, self.nsig).expand(3, 1, kernel_size, kernel_size)

    def params(self) -> dict:
        return {**super().params(), "kernel_size": self.kernel_size, "nsig": self.nsig}

    def _step_direction(self, grad: torch.Tensor, state: dict) -> torch.Tensor:
        smooth = F.conv2d(grad, self._kernel.to(grad), padding="same", groups=3)  # one kernel per channel
        return super()._step_direction(smooth, state)
