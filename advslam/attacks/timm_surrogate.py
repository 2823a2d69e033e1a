"""``timm:NAME`` and ``random:NAME`` surrogates: any timm classifier, with hub, cached or random weights.

Offline-first: pretrained weights are loaded from the local hub cache when they are there (no request), and
an offline machine gets one clear AttackError naming the offline alternatives within a second or two,
instead of huggingface_hub's ~30 s of retries.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from urllib.parse import urlparse

import torch

from advslam.attacks.imagenet_models import DEFAULT_MODEL, IMAGENET_MODELS
from advslam.attacks.surrogate_base import Classifier
from advslam.errors import AttackError
from advslam.core.provenance import sha256_file

OFFLINE_HINT = (f"offline alternatives: 'tflite:<shared>/{IMAGENET_MODELS[DEFAULT_MODEL].relpath}' "
                "(a real pretrained MobileNetV2), 'random:<timm arch>', 'feature:xfeat|aliked|disk', or "
                "weights=FILE with a downloaded checkpoint")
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


def timm_classifier(name: str, pretrained: bool, weights: str | Path | None, seed: int,
                    resolution: str) -> Classifier:
    """timm model ``name`` as a :class:`Classifier`: from ``weights`` (a checkpoint file) when given, else
    the pretrained hub weights (``pretrained``), else random weights drawn with ``seed``."""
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
