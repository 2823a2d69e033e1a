"""The adaptive attacker: a surrogate whose loss is taken *through* the defense (Athalye, Carlini and Wagner,
ICML 2018). The defense's :meth:`~advslam.defenses.base.Defense.forward` is BPDA where the defense is not
differentiable (straight-through: the true forward, the identity backward), the exact operation where it is;
for a randomised defense the loss is the mean over ``eot`` draws (expectation over transformation), drawn afresh
at every call from a generator seeded by the frame's content, the attack seed and the call's number, so a
frame's perturbation is reproducible and does not depend on which frames share its batch.
"""

from __future__ import annotations

import numpy as np
import torch

from advslam.attacks.surrogate_base import Surrogate
from advslam.core.provenance import sha256_json
from advslam.defenses.base import Pipeline
from advslam.errors import ConfigError

#: EOT draws per loss evaluation for a randomised defense when none is given.
DEFAULT_EOT = 8


class DefendedSurrogate(Surrogate):
    """``inner``'s loss on the defended image (see the module docstring)."""

    def __init__(self, inner: Surrogate, pipeline: Pipeline, eot: int | None = None, seed: int = 0):
        super().__init__()
        if eot is not None and (isinstance(eot, bool) or not isinstance(eot, int) or eot < 1):
            raise ConfigError(f"eot={eot!r}: give a whole number of draws >= 1")
        self.inner, self.pipeline, self.seed = inner, pipeline, int(seed)
        self.eot = (eot or DEFAULT_EOT) if pipeline.randomized else 1
        self.spec = f"{inner.spec}|defense:{pipeline.spec}" + (f"|eot:{self.eot}" if pipeline.randomized else "")
        self.weights_id, self.resolution = inner.weights_id, inner.resolution
        self.num_classes = getattr(inner, "num_classes", None)
        self.calls = 0  #: loss evaluations since :meth:`prepare` (numbers the EOT draws)
        self.draws = 0  #: defense draws made by :meth:`loss` in all (EOT's cost: eot per call)

    def cache_key(self) -> str:
        return sha256_json({"inner": self.inner.cache_key(), "defense": self.pipeline.spec, "eot": self.eot,
                            "seed": self.seed if self.pipeline.randomized else None})

    def _rng(self, x: torch.Tensor, call: int, draw: int) -> np.random.Generator | None:
        if not self.pipeline.randomized:
            return None
        from advslam.attacks.matchloss import content_seed

        return np.random.default_rng([self.seed, content_seed(x), call + 1, draw])  # prepare is call -1

    def _defended(self, x: torch.Tensor, clean: torch.Tensor, call: int, draw: int) -> torch.Tensor:
        """``x`` through the defense; a randomised one draws per image, seeded by that image's clean frame."""
        if not self.pipeline.randomized:
            return self.pipeline.forward(x)
        return torch.cat([self.pipeline.forward(x[i:i + 1], self._rng(clean[i], call, draw)) for i in range(len(x))])

    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> object:
        self.calls = 0
        self._clean = x_clean.detach()
        with torch.no_grad():  # the clean frame as the defended SLAM sees it (for a randomised one, one draw)
            return self.inner.prepare(self._defended(x_clean, x_clean, -1, 0), target)

    def loss(self, x: torch.Tensor, ctx: object) -> torch.Tensor:
        call, self.calls = self.calls, self.calls + 1
        # the draws are seeded by the clean frame's content (x moves each step; its frame does not)
        clean = self._clean if self._clean.shape == x.shape else x
        losses = [self.inner.loss(self._defended(x, clean, call, d), ctx) for d in range(self.eot)]
        self.draws += self.eot
        return torch.stack(losses).mean(dim=0)

    def forward(self, x: torch.Tensor):
        return self.inner(self.pipeline.forward(x))
