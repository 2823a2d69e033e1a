"""The attack registry: every perturbation method's name, class and options, declared once.

The CLI (``advslam attack``, ``advslam bank build``), :class:`~advslam.attacks.config.AttackConfig`, the
perturbation bank and the notebooks all read method names here, and every attack's *defaults* (PGD's step,
MI-FGSM's decay, ...) live in its class constructor only: callers pass ``None`` for "the method's default"
and the bank keys entries by the resolved values (``attack.params()``), so two paths asking for the same attack
always hit the same bank entry.

This module imports no torch: the classes are named by import path and loaded on first use, so the CLI can
build its choices without paying for torch.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from typing import Any

from advslam.errors import AttackError


@dataclass(frozen=True)
class Method:
    """One perturbation method.

    ``target`` is ``module:Class``; ``options`` are the extra keyword options its constructor takes beyond
    ``eps`` (and, for gradient attacks, the surrogate); ``surrogate`` says whether it needs one; ``iterative``
    whether ``steps`` / ``alpha`` / ``random_start`` apply.
    """

    name: str
    target: str
    summary: str
    surrogate: bool = True
    iterative: bool = False
    options: tuple[str, ...] = ()

    def load(self) -> type:
        module, _, cls = self.target.partition(":")
        return getattr(importlib.import_module(module), cls)

    def defaults(self) -> dict[str, Any]:
        """The constructor's own defaults for the options (``None`` = resolved from eps / steps there)."""
        sig = inspect.signature(self.load().__init__)
        return {k: p.default for k, p in sig.parameters.items()
                if k not in ("self", "surrogate", "eps") and p.default is not inspect.Parameter.empty}


_ITERATIVE_OPTIONS = ("steps", "alpha", "random_start")

#: Every method, in help order. A new attack is one class plus one line here.
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("fgsm", "advslam.attacks.fgsm:FGSM", "one signed-gradient step of size eps (the study's attack)"),
    Method("pgd", "advslam.attacks.pgd:PGD", "projected gradient descent, optional random start, optional warm "
           "start from the previous attacked frame's perturbation", iterative=True,
           options=(*_ITERATIVE_OPTIONS, "warm_start")),
    Method("mifgsm", "advslam.attacks.pgd:MIFGSM", "momentum iterative FGSM (Dong et al., 2018)",
           iterative=True, options=(*_ITERATIVE_OPTIONS, "decay")),
    Method("difgsm", "advslam.attacks.pgd:DIFGSM", "diverse-inputs (M-)I-FGSM (Xie et al., 2019)",
           iterative=True, options=(*_ITERATIVE_OPTIONS, "decay", "resize_rate", "diversity_prob")),
    Method("tifgsm", "advslam.attacks.pgd:TIFGSM", "translation-invariant DI-FGSM (Dong et al., 2019)",
           iterative=True, options=(*_ITERATIVE_OPTIONS, "decay", "resize_rate", "diversity_prob", "kernel_size",
                                    "nsig")),
    Method("noise", "advslam.attacks.noise:SignNoise", "random +-eps signs: the budget-matched control",
           surrogate=False, options=("block", "channels")),
    Method("universal", "advslam.attacks.universal:FixedPerturbation", "one stored delta added to every frame (a "
           "universal perturbation learned beforehand: advslam.attacks.universal)", surrogate=False,
           options=("perturbation",)),
    Method("square", "advslam.attacks.query:SquareAttack", "Square Attack on what the SLAM publishes (its tracking "
           "state and tracked map points), `queries` probes a frame: no gradient, no weights", surrogate=False,
           options=("queries",)),
)}
#: Methods that need surrogate gradients (what the bank stores).
GRADIENT_METHODS = tuple(n for n, m in METHODS.items() if m.surrogate)


def get_method(name: str) -> Method:
    """The registered method ``name``, or an AttackError listing the choices."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise AttackError(f"unknown attack method {name!r}; choose one of {', '.join(METHODS)}") from None


def make_attack(surrogate, method: str, eps: float, **options):
    """The attack object for a gradient method; options left out or ``None`` take the class defaults."""
    m = get_method(method)
    if not m.surrogate:
        raise AttackError(f"{method} needs no surrogate and has no attack object; it is generated per frame")
    # None (and False, the only boolean option's default) mean "not asked for": harmless on any method.
    given = {k: v for k, v in options.items() if v is not None and v is not False}
    unknown = set(given) - set(m.options)
    if unknown:
        raise AttackError(f"{method} takes the options {', '.join(m.options) or 'none'}, not {sorted(unknown)}")
    return m.load()(surrogate, eps, **given)
