"""Mid-layer feature disruption, ``midlayer:SPEC@LAYER``: push a classifier's intermediate feature map away
from the clean one.

Logit attacks overfit the surrogate's decision boundary; disrupting a mid-level feature map (edges, textures,
parts) transfers better, above all to dense tasks such as feature detection (Inkawhich et al., 2019, "Feature
space perturbations yield more transferable adversarial examples"; Zhou et al., 2018, "Transferable adversarial
perturbations"). The loss, ascended, is

    (||f(x) - f0||^2 - <f(x) - f0, f0>) / ||f0||^2        (f0 = f(x_clean); per sample: 0 on the clean frame)

The first term is the relative squared change; its gradient is 0 at the clean image, so PGD without a random
start would never leave it. The second, the shrinking of the map along its clean direction (the clean
activations suppressed), has a gradient there and starts the walk. ``f`` is the output of the module LAYER of
the classifier SPEC, which keeps its own preprocessing. The map is read with a forward hook that also ends the
forward there (nothing after the layer is computed); timm's ``forward_intermediates`` would serve timm models
only, and the TFLite graph replay has no such API.

LAYER: a module path of the classifier's network (``blocks.3`` for timm, ``ops.17`` for a TFLite graph); for a
TFLite graph also an op number (``17``) or a fragment of the output tensor's name (``expanded_conv_6/``: the
last op whose output name contains it, i.e. that block's output). Left out: the TFLite graph's middle op.
"""

from __future__ import annotations

import torch
from torch import nn

from advslam.attacks.surrogate_base import Classifier, Surrogate
from advslam.errors import AttackError
from advslam.core.provenance import sha256_json


class _Tapped(Exception):
    """Carries the tapped feature map out of the forward (and stops it there)."""

    def __init__(self, value: torch.Tensor):
        super().__init__("feature map tapped")
        self.value = value


def resolve_layer(net: nn.Module, layer: str | None, spec: str) -> str:
    """The module path of ``layer`` inside ``net`` (see the module docstring for the forms)."""
    ops = getattr(net, "ops", None)
    tensors = getattr(net, "tensors", None)
    is_tflite = isinstance(ops, nn.ModuleList) and isinstance(tensors, dict)
    if layer is None or layer == "":
        if not is_tflite:
            raise AttackError(f"midlayer:{spec} needs @LAYER, a module path of the network (e.g. @blocks.3)")
        return f"ops.{len(ops) // 2}"
    if is_tflite and layer.isdigit():
        if int(layer) >= len(ops):
            raise AttackError(f"midlayer:{spec}@{layer}: the graph has ops 0..{len(ops) - 1}")
        return f"ops.{int(layer)}"
    try:
        net.get_submodule(layer)
        return layer
    except AttributeError:
        pass
    if is_tflite:
        hits = [i for i, op in enumerate(ops) if layer in tensors[op.outputs[0]].name.split(";")[0]]
        if hits:
            return f"ops.{hits[-1]}"
    raise AttackError(f"midlayer:{spec}@{layer}: no module or tensor of that name; use a module path"
                      + (", an op number 0..%d or a fragment of a tensor name such as %r"
                         % (len(ops) - 1, tensors[ops[len(ops) // 2].outputs[0]].name.split(";")[0])
                         if is_tflite else " (print the network to see them)"))


class MidlayerSurrogate(Surrogate):
    """A classifier's intermediate feature map as the thing to disrupt (see the module docstring)."""

    num_classes = None  # the loss uses no labels: no targeted attacks

    def __init__(self, classifier: Classifier, layer: str):
        super().__init__()
        self.classifier, self.layer = classifier, layer
        self.spec = f"midlayer:{classifier.spec}@{layer}"
        self.weights_id, self.resolution = classifier.weights_id, classifier.resolution
        self._module = classifier.net.get_submodule(layer)

    def cache_key(self) -> str:
        return sha256_json({"spec": "midlayer", "classifier": self.classifier.cache_key(), "layer": self.layer,
                            "loss": "relative-squared-change-and-suppression"})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The feature map at ``layer`` for RGB ``x`` in [0, 1] (the classifier's own preprocessing)."""
        def tap(module, args, output):
            raise _Tapped(output[0] if isinstance(output, (list, tuple)) else output)

        handle = self._module.register_forward_hook(tap)
        try:
            self.classifier(x)
        except _Tapped as t:
            return t.value
        finally:
            handle.remove()
        raise AttackError(f"{self.spec}: the layer never ran in the forward pass; pick another layer")

    @torch.no_grad()
    def prepare(self, x_clean: torch.Tensor, target: torch.Tensor | None = None) -> dict:
        if target is not None:
            raise AttackError(f"{self.spec} has no classes: a targeted attack needs a classifier surrogate")
        f = self(x_clean)
        return {"features": f, "norm": f.flatten(1).pow(2).sum(1).clamp_min(1e-12)}

    def loss(self, x: torch.Tensor, ctx: dict) -> torch.Tensor:
        change = (self(x) - ctx["features"]).flatten(1)
        return (change.pow(2).sum(1) - (change * ctx["features"].flatten(1)).sum(1)) / ctx["norm"]


def midlayer_surrogate(classifier: Surrogate, layer: str | None) -> MidlayerSurrogate:
    """``midlayer:SPEC@LAYER`` on an already loaded classifier surrogate."""
    if not isinstance(classifier, Classifier):
        raise AttackError(f"midlayer:{classifier.spec}: mid-layer disruption needs a classifier (tflite:, timm:, "
                          "random:), not a feature network or an ensemble")
    return MidlayerSurrogate(classifier, resolve_layer(classifier.net, layer, classifier.spec))
