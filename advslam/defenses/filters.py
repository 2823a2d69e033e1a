"""The input defenses, each through a maintained implementation: JPEG and the median filter and Gaussian blur
from OpenCV, bit-depth reduction from Pillow; the randomised one adds seeded Gaussian noise (the noise of
randomised smoothing, which leaves the frame's geometry, and so the SLAM's, as it is). Each registers itself.

Why no random resize-and-pad (Xie et al., 2018): it moves every pixel, so keypoints no longer sit where the depth
image and the camera model put them, and a SLAM would be broken by the defense itself.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from advslam.defenses.base import Defense, register
from advslam.errors import ConfigError


def _whole(value: float, lo: int, hi: int, what: str, odd: bool = False) -> int:
    if value != int(value) or not lo <= value <= hi or (odd and int(value) % 2 == 0):
        raise ConfigError(f"{what} must be a whole number in {lo}..{hi}{' and odd' if odd else ''}, got {value:g}")
    return int(value)


@register
class Jpeg(Defense):
    """JPEG compression at ``quality`` (OpenCV's libjpeg), decoded again (Das et al., 2017; Guo et al., 2018)."""

    name, param_help = "jpeg", "QUALITY: 1..100"

    def __init__(self, value: float):
        super().__init__(_whole(value, 1, 100, "jpeg quality"))

    def apply(self, rgb, rng=None):
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.value])
        if not ok:
            raise ConfigError(f"{self.spec}: OpenCV could not encode a {rgb.shape} frame as JPEG")
        return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])


@register
class Median(Defense):
    """A median filter over ``k`` x ``k`` pixels (OpenCV), the feature squeezing of Xu et al. (2018)."""

    name, param_help = "median", "K: odd window, 3..15 px"

    def __init__(self, value: float):
        super().__init__(_whole(value, 3, 15, "median window", odd=True))

    def apply(self, rgb, rng=None):
        return cv2.medianBlur(np.ascontiguousarray(rgb), self.value)


@register
class BitDepth(Defense):
    """Bit-depth reduction to ``bits`` per channel (Pillow's posterize), Xu et al.'s (2018) other squeezer."""

    name, param_help = "bits", "BITS per channel: 1..7"

    def __init__(self, value: float):
        super().__init__(_whole(value, 1, 7, "bit depth"))

    def apply(self, rgb, rng=None):
        from PIL import Image, ImageOps

        return np.array(ImageOps.posterize(Image.fromarray(np.ascontiguousarray(rgb)), self.value))  # writable


@register
class GaussianBlur(Defense):
    """A Gaussian blur of standard deviation ``sigma`` px (OpenCV; the attacker's copy is torchvision's, exact and
    differentiable), on a kernel of 2 ceil(3 sigma) + 1 px with mirrored borders in both."""

    name, param_help = "blur", "SIGMA in px: > 0, <= 5"

    def __init__(self, value: float):
        if not 0 < value <= 5:
            raise ConfigError(f"blur sigma must be in (0, 5] px, got {value:g}")
        super().__init__(float(value))
        self.ksize = 2 * math.ceil(3 * self.value) + 1

    def apply(self, rgb, rng=None):
        return cv2.GaussianBlur(np.ascontiguousarray(rgb), (self.ksize, self.ksize), self.value,
                                borderType=cv2.BORDER_REFLECT_101)

    def forward(self, x, rng=None):
        from torchvision.transforms.functional import gaussian_blur

        return gaussian_blur(x, [self.ksize, self.ksize], [self.value, self.value])


@register
class GaussianNoise(Defense):
    """Additive Gaussian noise of ``sigma`` grey levels, drawn afresh for every frame (randomised: an adaptive
    attacker averages its gradient over draws, EOT). Rounded and clipped back to 8 bits."""

    name, param_help = "noise", "SIGMA in grey levels: > 0, <= 64"
    randomized = True

    def __init__(self, value: float):
        if not 0 < value <= 64:
            raise ConfigError(f"noise sigma must be in (0, 64] grey levels, got {value:g}")
        super().__init__(float(value))

    def _draw(self, shape, rng: np.random.Generator | None) -> np.ndarray:
        if rng is None:
            raise ConfigError(f"{self.spec} is randomised: give it a numpy Generator (the frame's or an EOT draw)")
        return rng.normal(0.0, self.value, size=shape)

    def apply(self, rgb, rng=None):
        return np.clip(np.rint(rgb + self._draw(rgb.shape, rng)), 0, 255).astype(np.uint8)

    def forward(self, x, rng=None):
        # the same draw for every image of the batch (one EOT sample), as (N, 3, H, W) in [0, 1]
        import torch

        n, c, h, w = x.shape
        noise = torch.from_numpy(self._draw((h, w, c), rng) / 255.0).to(x).permute(2, 0, 1)[None]
        return (x + noise).clamp(0, 1)
