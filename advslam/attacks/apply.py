"""Adding a perturbation to a camera frame, and measuring what a feature detector sees of it.

A perturbed frame is what a camera would deliver: clip(x + delta, 0, 1) rounded to uint8, so its L-infinity
distance to the clean frame is at most eps + 0.5/255. Feature detectors (ORB, SuperPoint, XFeat...) run on the
grey image, and an RGB perturbation whose channel signs disagree partly cancels in luma: at the same eps, FGSM
(whose channel signs often agree) changes the grey image more than random signs. ``perturbation_stats``
reports both numbers so runs can be compared at equal *grey* budget, not only equal eps.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from advslam.errors import AttackError

logger = logging.getLogger(__name__)

#: ITU-R BT.601 luma weights (R, G, B): what cv2.COLOR_RGB2GRAY applies.
LUMA_601 = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def apply_perturbation(rgb: np.ndarray, delta: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """uint8 HxWx3 ``rgb`` plus float ``delta`` (image units, [0, 1] scale) -> uint8 frame.

    With a boolean HxW ``mask``, only pixels where it is True change; the others are bit-identical to ``rgb``.
    """
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise AttackError(f"expected a uint8 HxWx3 RGB frame, got {rgb.dtype} {rgb.shape}")
    if delta.shape != rgb.shape:
        raise AttackError(f"perturbation shape {delta.shape} does not match the frame's {rgb.shape}")
    adv = np.rint(np.clip(rgb.astype(np.float32) / 255.0 + delta.astype(np.float32), 0.0, 1.0) * 255.0)
    adv = adv.astype(np.uint8)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != rgb.shape[:2]:
            raise AttackError(f"mask must be a boolean array of shape {rgb.shape[:2]}, got {mask.dtype} "
                              f"{mask.shape}")
        adv = np.where(mask[..., None], adv, rgb)
    return adv


def channel_sign_agreement(delta: np.ndarray) -> float:
    """Fraction of pixels whose three channel signs are equal and non-zero (1/4 for i.i.d. random signs)."""
    s = np.sign(delta)
    agree = (s[..., 0] == s[..., 1]) & (s[..., 1] == s[..., 2]) & (s[..., 0] != 0)
    return float(agree.mean())


def grey_delta(delta: np.ndarray) -> np.ndarray:
    """The change a perturbation makes to the BT.601 grey image (linear, before rounding), HxW."""
    return delta.astype(np.float32) @ LUMA_601


def perturbation_stats(delta: np.ndarray, eps: float | None = None, clean: np.ndarray | None = None) -> dict:
    """Channel sign agreement and grey-level change of a perturbation.

    ``mean_abs_grey`` is mean |delta . luma| in [0, 1] units and ``grey_rel_eps`` that over eps (1 when all
    channels agree everywhere, ~0.587 for i.i.d. random signs). With the ``clean`` uint8 frame, also the
    grey change actually delivered after clipping and uint8 rounding (``mean_abs_grey_uint8``, via OpenCV).
    """
    eps = float(np.abs(delta).max()) if eps is None else float(eps)
    g = np.abs(grey_delta(delta))
    out = {"channel_sign_agreement": channel_sign_agreement(delta), "mean_abs_grey": float(g.mean()),
           "grey_rel_eps": float(g.mean() / eps) if eps > 0 else 0.0, "eps": eps}
    if clean is not None:
        adv = apply_perturbation(clean, delta)
        g0 = cv2.cvtColor(clean, cv2.COLOR_RGB2GRAY).astype(np.float32)
        g1 = cv2.cvtColor(adv, cv2.COLOR_RGB2GRAY).astype(np.float32)
        out["mean_abs_grey_uint8"] = float(np.abs(g1 - g0).mean() / 255.0)
    return out


#: SSIM's window and constants: scikit-image's ``structural_similarity`` defaults (Wang et al.'s 7x7 uniform
#: window with the sample covariance, K1 = 0.01, K2 = 0.03).
SSIM_WIN, SSIM_K1, SSIM_K2 = 7, 0.01, 0.03


def ssim_grey(g0: np.ndarray, g1: np.ndarray, data_range: float = 255.0) -> float:
    """Mean SSIM of two uint8 grey images, as ``skimage.metrics.structural_similarity(g0, g1,
    data_range=255)`` computes it (to 1e-6; tested): the same window, covariance and border crop, with OpenCV's
    float32 box filter instead of scipy's float64 one, because per attacked frame scikit-image took 39 ms, a
    third of the XFeat front end's frame (this: 12 ms; ``benchmarks/attack_cost.py``)."""
    x, y = g0.astype(np.float32), g1.astype(np.float32)

    def box(a: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(a, cv2.CV_32F, (SSIM_WIN, SSIM_WIN), normalize=True, borderType=cv2.BORDER_REFLECT)

    ux, uy = box(x), box(y)
    uxx, uyy, uxy = box(x * x), box(y * y), box(x * y)
    n = SSIM_WIN * SSIM_WIN
    cov = np.float32(n / (n - 1))  # the sample covariance
    vx, vy, vxy = cov * (uxx - ux * ux), cov * (uyy - uy * uy), cov * (uxy - ux * uy)
    c1, c2 = np.float32((SSIM_K1 * data_range) ** 2), np.float32((SSIM_K2 * data_range) ** 2)
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    p = (SSIM_WIN - 1) // 2  # the pixels whose window lies inside the image, as scikit-image crops
    return float(s[p:-p, p:-p].mean(dtype=np.float64))


def image_distance(clean: np.ndarray, adv: np.ndarray) -> dict:
    """How perceptible the attack is: L-inf, L2 (image units in [0, 1]), PSNR (dB) of the frame SLAM sees
    against the clean one, and SSIM (:func:`ssim_grey`, scikit-image's) on the BT.601 grey images, as Wang et
    al. define it on luminance (1 = identical)."""
    d = adv.astype(np.float64) / 255.0 - clean.astype(np.float64) / 255.0
    mse = float(np.mean(d * d))
    g0, g1 = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (clean, adv))
    return {"linf": float(np.abs(d).max()), "l2": float(np.sqrt(np.sum(d * d))),
            "psnr_db": float(10 * np.log10(1.0 / mse)) if mse > 0 else float("inf"),
            "ssim": ssim_grey(g0, g1)}
