"""FGSM (Goodfellow et al., 2015): one signed-gradient step of size eps.

Untargeted by default: the label ascended against is the surrogate's clean top-1 (TUM has no labels).
Given ``target`` labels the loss is the negated cross-entropy to them (the surrogate's ``prepare`` decides).
"""

from __future__ import annotations

import logging

import torch

from advslam.attacks.base import Attack

logger = logging.getLogger(__name__)


class FGSM(Attack):
    """x_adv = clip(x + eps * sign(grad_x J(x, y)), 0, 1)."""

    def gradient_sign(self, x: torch.Tensor, target: torch.Tensor | None = None) -> torch.Tensor:
        """sign(grad) as int8 in {-1, 0, 1}: independent of eps, so the bank stores it once per frame.
        Zero gradients (pixels the loss does not see) keep sign 0 and are left unperturbed."""
        self._check_input(x)
        ctx = self.surrogate.prepare(x.detach(), target)
        return self.gradient(x, ctx).sign().to(torch.int8)

    def forward(self, x: torch.Tensor, target: torch.Tensor | None = None,
                generator: torch.Generator | None = None) -> torch.Tensor:
        sign = self.gradient_sign(x, target)
        return (x + self.eps * sign.to(x.dtype)).clamp_(0, 1)
