"""Surrogate networks: what the black-box attacker knows instead of the SLAM front end.

A spec string ``KIND:ARG`` names each one; :data:`SURROGATE_KINDS` owns the kinds and what builds each:

- ``timm:NAME``      any timm classifier, pretrained weights from the hub (or ``weights=FILE``);
- ``random:NAME``    the same timm architecture with random (seeded) weights: the "is it just noise?" control;
- ``tflite:PATH``    a real int8 TFLite ImageNet classifier rebuilt as a float, differentiable torch module;
                     PATH may also be a known model's name (:data:`~advslam.attacks.imagenet_models.IMAGENET_MODELS`);
- ``feature:NAME``   a learned local-feature network (``xfeat``, ``aliked``, ``disk``) with a loss that
                     suppresses the clean keypoints and pushes their descriptors away;
                     ``feature:NAME:match`` the white-box loss that breaks matching between frames;
- ``ensemble:SPEC+SPEC``  the mean of the members' losses (transfer: what fools several nets);
- ``midlayer:SPEC@LAYER`` mid-layer feature disruption on a classifier SPEC (``tflite:``/``timm:``/``random:``).

The interface they share (``prepare``/``loss``, the resolution policy) is :mod:`advslam.attacks.surrogate_base`.
This module imports torch and the loaders only when a surrogate is built, so CLI help can read the kinds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from advslam.attacks.imagenet_models import DEFAULT_MODEL, IMAGENET_MODELS, known_model_name, model_file
from advslam.errors import AttackError

if TYPE_CHECKING:
    import torch

    from advslam.attacks.surrogate_base import Surrogate


@dataclass(frozen=True)
class SurrogateKind:
    """One ``KIND:ARG`` spec form: its name, what ARG is, a one-line description and its builder
    ``build(arg, resolution, weights, seed) -> Surrogate``."""

    name: str
    arg: str
    help: str
    build: Callable[[str, str, str | Path | None, int], Surrogate]

    @property
    def form(self) -> str:
        return f"{self.name}:{self.arg}"


def _timm(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.timm_surrogate import timm_classifier

    return timm_classifier(arg, pretrained=True, weights=weights, seed=seed, resolution=resolution)


def _random(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.timm_surrogate import timm_classifier

    return timm_classifier(arg, pretrained=False, weights=None, seed=seed, resolution=resolution)


def _tflite(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.tflite_torch import tflite_classifier

    name = known_model_name(arg)
    # A file of that name in the working directory wins over the known model of the same name.
    path = model_file(name) if name is not None and not Path(arg).expanduser().is_file() else arg
    return tflite_classifier(path, resolution=resolution)


def _feature(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.feature_losses import feature_surrogate

    name, _, loss = arg.partition(":")
    return feature_surrogate(name, resolution=resolution, loss=loss or "clean")


def _ensemble(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.ensemble import EnsembleSurrogate

    members = arg.split("+")
    if len(members) < 2 or not all(members):
        raise AttackError(f"ensemble:{arg}: name two or more member specs joined by '+', e.g. "
                          "ensemble:tflite:mobilenet_v2_1.0_224_quant+tflite:mobilenet_v1_0.75_192_quant")
    return EnsembleSurrogate([load_surrogate(m, resolution=resolution, weights=weights, seed=seed)
                              for m in members])


def _midlayer(arg: str, resolution: str, weights: str | Path | None, seed: int) -> Surrogate:
    from advslam.attacks.midlayer import midlayer_surrogate

    spec, at, layer = arg.rpartition("@")
    if not at:
        spec, layer = arg, None
    return midlayer_surrogate(load_surrogate(spec, resolution=resolution, weights=weights, seed=seed), layer)


#: The surrogate kinds, in the order help text lists them.
SURROGATE_KINDS: dict[str, SurrogateKind] = {k.name: k for k in (
    SurrogateKind("timm", "NAME", "a timm classifier with pretrained weights (hub cache, or weights=FILE)", _timm),
    SurrogateKind("random", "NAME", "a timm architecture with seeded random weights (the noise control)",
                  _random),
    SurrogateKind("tflite", "PATH", "a quantized TFLite ImageNet classifier, or a known one by name: "
                  + ", ".join(IMAGENET_MODELS), _tflite),
    SurrogateKind("feature", "NAME[:LOSS]", "a learned local-feature network, attacked through its keypoints "
                  "(LOSS: clean, the default, or match: breaks matching between frames)", _feature),
    SurrogateKind("ensemble", "SPEC+SPEC", "the mean loss of two or more surrogates, each with its own "
                  "preprocessing", _ensemble),
    SurrogateKind("midlayer", "SPEC[@LAYER]", "a classifier's intermediate feature map pushed away from the clean "
                  "one (LAYER: a module path, an op number or a TFLite tensor-name fragment)", _midlayer),
)}
#: The spec forms, for CLI help: ``timm:NAME, random:NAME, tflite:PATH, feature:NAME[:LOSS], ...``.
SURROGATE_HELP = ", ".join(k.form for k in SURROGATE_KINDS.values())


def default_surrogate() -> str:
    """The study's surrogate, the real pretrained MobileNetV2 (TFLite), as a spec: the file from
    ADVSLAM_SHARED, else the cache, else downloaded and checked against its sha256."""
    return f"tflite:{model_file(DEFAULT_MODEL)}"


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a torch.device, or an AttackError when it is malformed or not present on this machine;
    ``auto``: the first CUDA GPU when there is one, else the CPU."""
    import torch

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise AttackError(f"device {device!r} is not a torch device; use cpu or cuda[:N], or auto") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise AttackError(f"device {device!r}: no CUDA GPU is available on this machine (torch "
                              f"{torch.__version__}, CUDA build {torch.version.cuda}); use the cpu device "
                              "(--device cpu)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise AttackError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s); "
                              f"use one of cuda:0..cuda:{torch.cuda.device_count() - 1}, or cpu")
    return dev


def load_surrogate(spec: str, resolution: str = "native", weights: str | Path | None = None,
                   device: str | torch.device = "cpu", seed: int = 0) -> Surrogate:
    """Build the surrogate a spec string names (see module docstring), in eval mode, on ``device``.

    Args:
        spec: ``KIND:ARG`` with KIND one of :data:`SURROGATE_KINDS` (ensemble and midlayer nest specs).
        resolution: ``native`` (full frame) or ``resize`` (to the network's input size, differentiably).
        weights: a checkpoint file for a ``timm:`` surrogate.
        device: checked first, so a missing GPU fails before any weights are read.
        seed: the random weights of a ``random:`` surrogate.
    """
    from advslam.attacks.surrogate_base import check_resolution

    kind, _, arg = spec.partition(":")
    if not arg:
        raise AttackError(f"surrogate spec {spec!r} must look like KIND:ARG, one of {SURROGATE_HELP}")
    if kind not in SURROGATE_KINDS:
        raise AttackError(f"unknown surrogate kind {kind!r} in {spec!r}; use one of {SURROGATE_HELP}")
    dev = check_device(device)
    check_resolution(resolution)
    sur = SURROGATE_KINDS[kind].build(arg, resolution, weights, seed)
    for p in sur.parameters():
        p.requires_grad_(False)
    return sur.to(dev).eval()
