"""Surrogate networks: what the black-box attacker knows instead of the SLAM front end.

A spec string names each one:

- ``timm:NAME``      any timm classifier, pretrained weights from the hub (or ``weights=FILE``);
- ``random:NAME``    the same timm architecture with random (seeded) weights: the "is it just noise?" control;
- ``tflite:PATH``    a real int8 TFLite ImageNet classifier rebuilt as a float, differentiable torch module;
- ``feature:NAME``   a learned local-feature network (``xfeat``, ``aliked``, ``disk``) with a loss that
                     suppresses the clean keypoints and pushes their descriptors away.

Every surrogate maps RGB in [0, 1], shape (N, 3, H, W), to what its loss needs, and exposes one loss that
the attacks *ascend*: ``loss(x, ctx)`` with ``ctx = prepare(x_clean, target)``. For classifiers ``prepare``
returns labels (the clean top-1, or the target) and the loss is cross-entropy (negated when targeted).

Resolution policy: ``native`` runs the network on the full frame (classifiers are fully convolutional up to
their global pool); ``resize`` differentiates through a bilinear resize to the network's input size, so the
perturbation is still full resolution.
"""

from __future__ import annotations

import logging
import os
import socket
from pathlib import Path
from urllib.parse import urlparse

import torch
import torch.nn.functional as F
from torch import nn

from advslam.errors import AttackError
from advslam.provenance import sha256_file, sha256_json

logger = logging.getLogger(__name__)

RESOLUTIONS = ("native", "resize")
OFFLINE_HINT = ("offline alternatives: 'tflite:<shared>/models/imagenet/mobilenet_v2_1.0_224_quant.tflite' "
                "(a real pretrained MobileNetV2), 'random:<timm arch>', 'feature:xfeat|aliked|disk', or "
                "weights=FILE with a downloaded checkpoint")


class Surrogate(nn.Module):
    """Base class. Subclasses set ``spec``, ``weights_id`` and implement ``forward``, ``prepare``, ``loss``."""

    spec: str = ""
    #: Content hash of the weights (file sha256, or seed for random weights): part of every cache key.
    weights_id: str = ""
    resolution: str = "native"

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
        if resolution not in RESOLUTIONS:
            raise AttackError(f"resolution {resolution!r} unknown; use one of {RESOLUTIONS}")
        self.net = net.eval()
        self.spec, self.weights_id, self.resolution = spec, weights_id, resolution
        self.input_size = tuple(input_size)
        self.num_classes = num_classes
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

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


#: Files timm looks for in a hub repo, in its own order of preference.
_HUB_FILES = ("model.safetensors", "pytorch_model.bin", "open_clip_pytorch_model.bin")
PROBE_TIMEOUT_S = 2.0


def _hub_reachable(url: str, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """One TCP connect to the hub (or the HTTPS proxy in between): huggingface_hub's own retries take ~30 s
    to give up offline, this takes at most ``timeout``."""
    proxy = os.environ.get("HTTPS_PROXY") or os.environ.get("https_proxy")
    target = urlparse(proxy or url)
    port = target.port or (443 if target.scheme == "https" else 80)
    try:
        with socket.create_connection((target.hostname, port), timeout=timeout):
            return True
    except OSError:
        return False


def _cached_or_reachable(name: str) -> Path | None:
    """The locally cached pretrained weights of timm model ``name`` (loaded from disk, no hub request), or None
    when they are not cached but the hub answers. Raises AttackError at once, naming the offline alternatives,
    when neither holds."""
    from huggingface_hub import constants, try_to_load_from_cache
    from timm.models import get_pretrained_cfg

    cfg = get_pretrained_cfg(name)
    if cfg is None or not (cfg.hf_hub_id or cfg.url):
        raise AttackError(f"timm model {name!r} has no pretrained weights; use random:{name} or weights=FILE")
    if cfg.hf_hub_id:
        repo = cfg.hf_hub_id.split("@")[0]
        for f in (cfg.hf_hub_filename,) if cfg.hf_hub_filename else _HUB_FILES:
            hit = try_to_load_from_cache(repo, f)
            if isinstance(hit, str):
                return Path(hit)
    if cfg.url:
        hit = Path(torch.hub.get_dir()) / "checkpoints" / Path(urlparse(cfg.url).path).name
        if hit.is_file():
            return hit
    where = constants.ENDPOINT if cfg.hf_hub_id else cfg.url
    if constants.HF_HUB_OFFLINE:
        raise AttackError(f"timm:{name}: weights are not in the local cache and HF_HUB_OFFLINE is set; "
                          + OFFLINE_HINT)
    if not _hub_reachable(where):
        raise AttackError(f"timm:{name}: weights are not in the local cache and {urlparse(where).hostname} is "
                          "unreachable (offline?); " + OFFLINE_HINT)
    return None


def _timm_classifier(name: str, pretrained: bool, weights: str | Path | None, seed: int,
                     resolution: str) -> Classifier:
    import timm

    if name not in timm.list_models(pretrained=False) and name.split(".")[0] not in timm.list_models():
        raise AttackError(f"unknown timm model {name!r}; see timm.list_models()")
    if weights is not None:
        weights = Path(weights)
        if not weights.is_file():
            raise AttackError(f"weights file {weights} not found")
        net = timm.create_model(name, pretrained=False)
        state = torch.load(weights, map_location="cpu", weights_only=True)
        net.load_state_dict(state.get("state_dict", state) if isinstance(state, dict) else state)
        wid = sha256_file(weights)
    elif pretrained:
        cached = _cached_or_reachable(name)
        overlay = {"file": str(cached), "source": ""} if cached else None
        try:
            net = timm.create_model(name, pretrained=True, pretrained_cfg_overlay=overlay)
        except Exception as exc:  # hub errors come as many types (OSError, HTTPError, LocalEntryNotFound)
            raise AttackError(f"cannot load pretrained weights for timm:{name} ({type(exc).__name__}: {exc}); "
                              + OFFLINE_HINT) from exc
        wid = f"timm-hub:{net.pretrained_cfg.get('hf_hub_id') or name}"
    else:
        torch.manual_seed(seed)
        net = timm.create_model(name, pretrained=False)
        wid = f"random-seed:{seed}"
    cfg = net.pretrained_cfg
    return Classifier(net, spec=("timm:" if pretrained or weights else "random:") + name, weights_id=wid,
                      mean=cfg.get("mean", (0.485, 0.456, 0.406)), std=cfg.get("std", (0.229, 0.224, 0.225)),
                      input_size=tuple(cfg.get("input_size", (3, 224, 224))[1:]),
                      num_classes=net.num_classes, resolution=resolution)


def load_surrogate(spec: str, resolution: str = "native", weights: str | Path | None = None,
                   device: str | torch.device = "cpu", seed: int = 0) -> Surrogate:
    """Build the surrogate a spec string names (see module docstring), in eval mode, on ``device``."""
    kind, _, arg = spec.partition(":")
    if not arg:
        raise AttackError(f"surrogate spec {spec!r} must look like KIND:ARG with KIND in "
                          "timm, random, tflite, feature")
    if kind == "timm":
        sur: Surrogate = _timm_classifier(arg, pretrained=True, weights=weights, seed=seed, resolution=resolution)
    elif kind == "random":
        sur = _timm_classifier(arg, pretrained=False, weights=None, seed=seed, resolution=resolution)
    elif kind == "tflite":
        from advslam.attacks.tflite_torch import tflite_classifier

        sur = tflite_classifier(arg, resolution=resolution)
    elif kind == "feature":
        from advslam.attacks.feature_surrogate import feature_surrogate

        sur = feature_surrogate(arg, resolution=resolution)
    else:
        raise AttackError(f"unknown surrogate kind {kind!r} in {spec!r}; use timm, random, tflite or feature")
    for p in sur.parameters():
        p.requires_grad_(False)
    return sur.to(device).eval()
