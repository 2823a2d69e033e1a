"""The surrogate interface the attacks drive, and the stock ImageNet classifier behind it.

Every surrogate maps RGB in [0, 1], shape (N, 3, H, W), to what its loss needs, and exposes one loss that
the attacks *ascend*: ``loss(x, ctx)`` with ``ctx = prepare(x_clean, target)``. For classifiers ``prepare``
returns labels (the clean top-1, or the target) and the loss is cross-entropy (negated when targeted).

Resolution policy (:data:`RESOLUTIONS`): ``native`` runs the network on the full frame (classifiers are fully
convolutional up to their global pool); ``resize`` differentiates through a bilinear resize to the network's
input size, so the perturbation is still full resolution.

This module is the bottom of the surrogate layer: the loaders (:mod:`~advslam.attacks.timm_surrogate`,
:mod:`~advslam.attacks.tflite_torch`, :mod:`~advslam.attacks.feature_surrogate`) build on it and
:mod:`~advslam.attacks.surrogates` dispatches to them, so no loader needs the dispatcher.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from advslam.attacks import RESOLUTIONS  # noqa: F401  (its torch-free home, so the CLI can offer it)
from advslam.errors import AttackError
from advslam.core.provenance import sha256_json


def check_resolution(resolution: str) -> str:
    """``resolution`` if it is one of :data:`RESOLUTIONS`, else an AttackError naming it."""
    if resolution not in RESOLUTIONS:
        raise AttackError(f"resolution {resolution!r} unknown; use one of {RESOLUTIONS}")
    return resolution


class Surrogate(nn.Module):
    """Base class. Subclasses set ``spec``, ``weights_id`` and implement ``forward``, ``prepare``, ``loss``."""

    spec: str = ""
    #: Content hash of the weights (file sha256, or seed for random weights): part of every cache key.
    weights_id: str = ""
    resolution: str = "native"

    @property
    def top1_cross_entropy(self) -> bool:
        """Capability: ``prepare(x)`` is the top-1 of ``self(x)`` and ``loss`` the cross-entropy of
        ``self(x)`` to it. An untargeted attack may then take both from one forward pass (FGSM does)."""
        return False

    def cache_key(self) -> str:
        return sha256_json({"spec": self.spec, "weights": self.weights_id, "resolution": self.resolution,
                            "resize": "bilinear-antialias"})

    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> object:
        raise NotImplementedError

    def loss(self, x: torch.Tensor, ctx: object) -> torch.Tensor:
        """Per-sample loss (N,) to be increased by the attack."""
        raise NotImplementedError


class Classifier(Surrogate):
    """An ImageNet classifier with its own input normalization inside."""

    def __init__(self, net: nn.Module, spec: str, weights_id: str, mean, std, input_size: tuple[int, int],
                 num_classes: int, resolution: str = "native"):
        super().__init__()
        self.net = net.eval()
        self.spec, self.weights_id, self.resolution = spec, weights_id, check_resolution(resolution)
        self.input_size = tuple(input_size)
        self.num_classes = num_classes
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    @property
    def top1_cross_entropy(self) -> bool:
        # True only while prepare and loss are this class' own: a subclass overriding either changes them.
        t = type(self)
        return t.prepare is Classifier.prepare and t.loss is Classifier.loss

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.resolution == "resize" and tuple(x.shape[-2:]) != self.input_size:
            # Antialiased: a plain bilinear 640x480 -> 224 reads only ~61% of the pixels, leaving the rest
            # with zero gradient (never perturbed); the antialias filter gives every pixel a gradient.
            x = F.interpolate(x, size=self.input_size, mode="bilinear", align_corners=False, antialias=True)
        logits = self.net((x - self.mean) / self.std)
        if logits.ndim != 2 or logits.shape != (x.shape[0], self.num_classes):
            raise AttackError(f"surrogate {self.spec} returned logits of shape {tuple(logits.shape)}, expected "
                              f"({x.shape[0]}, {self.num_classes}); the network does not pool globally")
        return logits

    @torch.no_grad()
    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> dict:
        if target is not None:
            return {"labels": target.to(x_clean.device), "targeted": True}
        return {"labels": self(x_clean).argmax(1), "targeted": False}

    def loss(self, x: torch.Tensor, ctx: dict) -> torch.Tensor:
        ce = F.cross_entropy(self(x), ctx["labels"], reduction="none")
        return -ce if ctx["targeted"] else ce
