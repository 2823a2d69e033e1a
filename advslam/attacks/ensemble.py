"""An ensemble of surrogates, ``ensemble:SPEC+SPEC``: the attack ascends the mean of the members' losses.

A perturbation that fools several networks at once transfers better to an unseen one (Liu et al., 2017, "Delving
into transferable adversarial examples"; Dong et al., 2018, average the losses as here). Each member keeps its
own preprocessing (input normalization, resize policy, keypoint selection), since ``loss`` runs each member on the
same RGB frame in [0, 1]. Classifier members are combined in loss space, not logit space, so classifiers with
different label sets and feature networks (no labels) can share an ensemble; a targeted attack needs every
member to be a classifier over the same classes.
"""

from __future__ import annotations

import torch
from torch import nn

from advslam.attacks.surrogate_base import Surrogate
from advslam.errors import AttackError
from advslam.core.provenance import sha256_json


class EnsembleSurrogate(Surrogate):
    """The mean of the members' per-sample losses; ``prepare`` prepares each member on the clean frame."""

    def __init__(self, members: list[Surrogate]):
        super().__init__()
        if len(members) < 2:
            raise AttackError(f"an ensemble needs two or more surrogates, got {len(members)}")
        self.members = nn.ModuleList(members)
        self.spec = "ensemble:" + "+".join(m.spec for m in members)
        self.weights_id = sha256_json([m.weights_id for m in members])
        resolutions = {m.resolution for m in members}
        self.resolution = resolutions.pop() if len(resolutions) == 1 else "mixed"
        classes = {getattr(m, "num_classes", None) for m in members}
        #: The members' common class count, or None (no targeted attacks) when they differ or have none.
        self.num_classes = classes.pop() if len(classes) == 1 else None

    def cache_key(self) -> str:
        # The members' own keys, in order: every option that changes a member's loss changes the ensemble's.
        return sha256_json({"spec": "ensemble", "members": [m.cache_key() for m in self.members]})

    def forward(self, x: torch.Tensor) -> list:
        return [m(x) for m in self.members]

    @torch.no_grad()
    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> list:
        if target is not None and self.num_classes is None:
            raise AttackError(f"{self.spec}: a targeted attack needs every member to be a classifier over the "
                              "same classes")
        return [m.prepare(x_clean, target) for m in self.members]

    def loss(self, x: torch.Tensor, ctx: list) -> torch.Tensor:
        return torch.stack([m.loss(x, c) for m, c in zip(self.members, ctx)]).mean(dim=0)
