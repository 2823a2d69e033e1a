"""The white-box loss that breaks *matching between frames*: ``feature:NAME:match``.

Why the clean-distance loss of :class:`~advslam.attacks.feature_surrogate.FeatureSurrogate` fails on SLAM: it
pushes every frame's descriptors away from that frame's own clean descriptors, and two consecutive frames see
nearly the same content, so their gradients, and their attacked descriptors, move the same way: they still
match each other and the map. This loss attacks the *geometry* of the matches instead, with a random draw
per frame:

    (mean score at displaced points - mean of the `focus` highest scores at the clean keypoints) / clean score
      + weight * (1 - mean cos(desc at the clean keypoints and on a grid, clean desc))      (weight 10)

Each clean keypoint gets a displaced twin ``shift`` px away (a random direction, radius uniform in
[shift/2, shift]), drawn from a generator seeded by the frame's *content* (the sha256 of its 8-bit pixels):
the detector's top-k move off the scene's corners to points that differ from frame to frame by more than
PnP's reprojection threshold (3 px), so what still matches by descriptor lands in the wrong place and RANSAC
rejects it, and consecutive frames (different content, different draw) are displaced independently. The
descriptor term, on the clean keypoints and a dense grid (stride ``grid`` px: the attacked frame's keypoints
can appear anywhere), is the clean-distance loss' own. Suppression acts on the ``focus`` clean keypoints that
score highest *at the current iterate*: the survivors the front end would still pick (a mean over all of them
spends the steps on points already suppressed; on real fr1_xyz pairs focusing cut the correct matches left by
a further 15-35 %). A frame always gets the same draw, as the bank keys entries by content too.
"""

from __future__ import annotations

import hashlib
import math

import torch

from advslam.attacks.feature_surrogate import FeatureSurrogate
from advslam.errors import AttackError
from advslam.core.provenance import sha256_json


def content_seed(x: torch.Tensor) -> int:
    """A 63-bit seed from one image's 8-bit pixels (C, H, W in [0, 1]): what the frame shows, not its index."""
    pixels = (x.detach().clamp(0, 1) * 255).round().to(torch.uint8).cpu().contiguous().numpy()
    return int.from_bytes(hashlib.sha256(pixels.tobytes()).digest()[:8], "little") >> 1


def grid_points(height: int, width: int, stride: int, border: int) -> torch.Tensor:
    """Pixel centres (K, 2) (x, y) of a ``stride`` grid, at least ``border`` px inside the image."""
    ys = torch.arange(border + stride // 2, height - border, stride, dtype=torch.float32)
    xs = torch.arange(border + stride // 2, width - border, stride, dtype=torch.float32)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx.flatten(), gy.flatten()], dim=-1)


def displaced(kpts: torch.Tensor, shift: float, seed: int, hw: tuple[int, int], border: int) -> torch.Tensor:
    """``kpts`` (K, 2) each moved a random ``shift/2 .. shift`` px in a random direction, kept inside."""
    g = torch.Generator().manual_seed(seed)
    angle = torch.rand(len(kpts), generator=g) * (2 * math.pi)
    radius = shift * (0.5 + 0.5 * torch.rand(len(kpts), generator=g))
    step = torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], dim=-1).to(kpts)
    h, w = hw
    lo = torch.tensor([border, border], dtype=kpts.dtype, device=kpts.device)
    hi = torch.tensor([w - 1 - border, h - 1 - border], dtype=kpts.dtype, device=kpts.device)
    return torch.maximum(torch.minimum((kpts + step).round(), hi), lo)


class MatchSurrogate(FeatureSurrogate):
    """A feature network attacked so that consecutive frames stop matching (see the module docstring)."""

    loss_name = "match"

    # top_k 4096: every salient point of a 640x480 frame (XFeat keeps about one per 8x8 cell, 4800 cells), so
    # the front end's top 1000 cannot fall back on undisplaced runner-up corners. weight 10: the score term is
    # O(1) while 10 PGD steps at eps 0.03 move descriptor cosines by only ~0.2; on two real fr1_xyz pairs the
    # correct matches left fell from 168 (weight 1) to ~100, flat from weight 6 to 30.
    def __init__(self, name: str, adapter, weights_id: str, top_k: int = 4096, border: int = 8,
                 shift: float = 8.0, weight: float = 10.0, grid: int = 8, focus: int = 256):
        super().__init__(name, adapter, weights_id, top_k=top_k, border=border)
        if not shift > 0:
            raise AttackError(f"feature:{name}:match: shift={shift!r} must be > 0 px")
        if isinstance(grid, bool) or not isinstance(grid, int) or grid < 1:
            raise AttackError(f"feature:{name}:match: grid={grid!r} must be a whole number of px >= 1")
        if isinstance(focus, bool) or not isinstance(focus, int) or focus < 1:
            raise AttackError(f"feature:{name}:match: focus={focus!r} must be a whole number of keypoints >= 1")
        self.spec = f"feature:{name}:{self.loss_name}"
        self.shift, self.weight, self.grid, self.focus = float(shift), float(weight), grid, focus

    def cache_key(self) -> str:
        return sha256_json({"spec": self.spec, "weights": self.weights_id, "resolution": self.resolution,
                            "top_k": self.top_k, "border": self.border, "shift": self.shift,
                            "weight": self.weight, "grid": self.grid, "focus": self.focus, "draw": "content-sha256"})

    @torch.no_grad()
    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> dict:
        ctx = super().prepare(x_clean, target)
        n, _, h, w = x_clean.shape
        kpts = ctx["keypoints"]
        twins = torch.stack([displaced(kpts[i], self.shift, content_seed(x_clean[i]), (h, w), self.border)
                             for i in range(n)])
        grid = grid_points(h, w, self.grid, self.border).to(x_clean).expand(n, -1, -1)
        points = torch.cat([kpts, grid], dim=1)
        _, desc = self.adapter.score_and_describe(x_clean, points)
        ctx.update(twins=twins, points=points, point_descriptors=desc)
        return ctx

    def loss(self, x: torch.Tensor, ctx: dict) -> torch.Tensor:
        k = ctx["keypoints"].shape[1]
        score, desc = self.adapter.score_and_describe(x, torch.cat([ctx["points"], ctx["twins"]], dim=1))
        survivors = score[:, :k].topk(min(self.focus, k), dim=1).values.mean(dim=1)
        displace = (score[:, -k:].mean(dim=1) - survivors) / ctx["score_scale"]
        decorrelation = 1.0 - (desc[:, :-k] * ctx["point_descriptors"]).sum(-1).mean(dim=1)
        return displace + self.weight * decorrelation
