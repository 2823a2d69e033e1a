"""One attack of the study as a value: method, budget, surrogate, schedule and modality (no torch here).

Options left ``None`` take the defaults of the class that uses them (the attack's constructor, the schedule's),
so a default lives in one place; every value is checked when the config is made, before any output exists.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from advslam.attacks import RESOLUTIONS
from advslam.attacks.checks import check_eps
from advslam.attacks.registry import METHODS, get_method
from advslam.attacks.schedules import schedule_options
from advslam.errors import AdvslamError, ConfigError

MODALITIES = ("rgb", "depth", "rgbd")
#: Options of the schedules, by the AttackConfig field that carries each.
_SCHEDULE_FIELDS = ("rate", "phase", "window", "signal", "detector", "count")


@dataclass(frozen=True)
class AttackConfig:
    """One attack of the study. ``method="none"`` is the clean baseline."""

    method: str = "none"
    surrogate: str | None = None
    eps: float = 0.05
    targeted: bool = False
    steps: int | None = None  #: iterative methods; None = the method's default
    alpha: float | None = None  #: iterative step; None = the method's default
    random_start: bool = False
    #: PGD: start each attacked frame from the previous attacked frame's perturbation (the first from the random
    #: or clean start); consecutive frames are nearly the same image, so fewer steps may reach as far
    warm_start: bool = False
    #: the attacker knows the SLAM's input defense (``SlamConfig.defense``) and differentiates through it: BPDA
    #: where it is not differentiable, EOT over ``eot`` draws where it is randomised (advslam.defenses.adaptive)
    adaptive: bool = False
    eot: int | None = None  #: EOT draws per gradient for a randomised defense; None = the default (8)
    seed: int = 0  #: seeds everything random of the run: noise, random starts, input diversity, target labels
    block: int | None = None  #: noise control: constant over BxB blocks (None = 1)
    channels: str | None = None  #: noise control: "independent" (None) or "shared" across RGB
    perturbation: str | None = None  #: universal: the file of the stored delta (advslam.attacks.universal.save)
    queries: int | None = None  #: square: probes of the SLAM per attacked frame; None = the default (20)
    resolution: str = "native"
    schedule: str = "all"
    rate: str | None = None
    phase: int | None = None
    window: int | None = None
    signal: str | None = None
    detector: str | None = None
    count: int | None = None  #: random-frames control: how many frames to attack
    modality: str = "rgb"
    #: depth budget (modality depth/rgbd) in multiples of the Kinect's depth noise sigma(z) = 1.425e-3 z^2 m per
    #: pixel; None = the legacy eps x 10 m. The RGB budget stays ``eps``.
    depth_sigma: float | None = None

    def __post_init__(self) -> None:
        try:
            self._check()
        except ConfigError:
            raise
        except AdvslamError as exc:  # an AttackError from a shared check: one error type for a bad config
            raise ConfigError(str(exc)) from None

    def _check(self) -> None:
        if self.method != "none":
            method = get_method(self.method)
            check_eps(self.eps)
            if method.surrogate and not self.surrogate:
                raise ConfigError(f"method {self.method!r} needs a surrogate spec (e.g. tflite:PATH)")
            if not method.surrogate and self.surrogate:
                raise ConfigError(f"method {self.method!r} uses no surrogate; drop surrogate={self.surrogate!r}")
            unused = [k for k, v in self._option_values().items() if k not in method.options and v not in
                      (None, False)]
            if unused:
                raise ConfigError(f"method {self.method!r} takes {', '.join(method.options) or 'no options'}; "
                                  f"{', '.join(unused)} would be ignored")
            if self.method == "square" and self.schedule in ("spatial", "spatial-random"):
                raise ConfigError("the square query attack searches the whole frame; a spatial schedule would mask "
                                  "what it searched: use another schedule")
            if self.method == "square" and self.modality != "rgb":
                raise ConfigError(f"the square query attack perturbs the RGB frame; modality {self.modality!r} "
                                  "is not supported: use modality='rgb'")
            if self.method == "universal" and not self.perturbation:
                raise ConfigError("method 'universal' adds a stored delta: give perturbation=PATH (a file saved by "
                                  "advslam.attacks.universal.save)")
            if self.targeted and not method.surrogate:
                raise ConfigError(f"method {self.method!r} cannot be targeted (it has no classifier)")
        if self.modality not in MODALITIES:
            raise ConfigError(f"unknown modality {self.modality!r}; choose one of {', '.join(MODALITIES)}")
        if self.depth_sigma is not None:
            if self.modality == "rgb":
                raise ConfigError(f"depth_sigma={self.depth_sigma!r} is a depth budget; give modality='depth' or "
                                  "'rgbd', or drop it")
            from advslam.attacks.depth import check_sigma_k

            check_sigma_k(self.depth_sigma)
        if self.resolution not in RESOLUTIONS:
            raise ConfigError(f"unknown resolution {self.resolution!r}; choose one of {', '.join(RESOLUTIONS)}")
        allowed = schedule_options(self.schedule)
        unused = [f"{k}={getattr(self, k)!r}" for k in _SCHEDULE_FIELDS
                  if getattr(self, k) is not None and k not in allowed]
        if unused:
            raise ConfigError(f"the {self.schedule!r} schedule takes {', '.join(allowed) or 'no options'}; "
                              f"{', '.join(unused)} would be ignored")
        if self.schedule == "rate" and self.rate is None:
            raise ConfigError("the rate schedule needs rate=F (F = 1, 1/2, ..., 1/7)")
        if self.schedule in ("spatial", "spatial-random") and not self.detector:
            raise ConfigError("the spatial schedule needs a detector spec (darknet:CFG:WEIGHTS, onnx:PATH, oracle)")
        if (self.adaptive or self.eot is not None) and not (self.method != "none" and get_method(self.method).surrogate):
            raise ConfigError(f"adaptive / eot: method {self.method!r} has no gradient to take through a defense; "
                              "use a gradient method (fgsm, pgd, ...)")
        if self.eot is not None and not self.adaptive:
            raise ConfigError(f"eot={self.eot!r} is the adaptive attacker's: give adaptive=True or drop it")
        if self.eot is not None and (isinstance(self.eot, bool) or not isinstance(self.eot, int) or self.eot < 1):
            raise ConfigError(f"eot={self.eot!r}: give a whole number of draws >= 1")
        if self.warm_start and self.modality != "rgb":
            raise ConfigError(f"warm_start chains the RGB perturbations of consecutive frames; modality "
                              f"{self.modality!r} attacks depth too: use modality='rgb' or drop warm_start")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} must be a whole number >= 0")

    def _option_values(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("steps", "alpha", "random_start", "warm_start", "block", "channels",
                                              "perturbation", "queries")}

    def attack_options(self) -> dict[str, Any]:
        """The options this config gives its method (unset ones left out: the method's defaults apply)."""
        if self.method == "none":
            return {}
        allowed = get_method(self.method).options
        return {k: v for k, v in self._option_values().items() if k in allowed and v is not None}

    def schedule_options(self) -> dict[str, Any]:
        """The options this config gives its schedule (the detector is loaded by the caller)."""
        out = {k: getattr(self, k) for k in _SCHEDULE_FIELDS if k != "detector" and getattr(self, k) is not None}
        if "seed" in schedule_options(self.schedule):  # the controls draw their frames / boxes from the run seed
            out["seed"] = self.seed
        return out

    @property
    def needs_surrogate(self) -> bool:
        return self.method != "none" and get_method(self.method).surrogate

    @property
    def label(self) -> str:
        """A short human-readable name for tables and directory names."""
        if self.method == "none":
            return "baseline"
        parts = [self.method, f"eps{self.eps:g}", self.schedule]
        if self.schedule == "rate":
            parts.append(str(self.rate).replace("/", "of"))
        if self.schedule in ("random", "spatial-random") and get_method(self.method).surrogate:
            parts.append(f"seed{self.seed}")
        if self.modality != "rgb":
            parts.append(self.modality)
        if self.depth_sigma is not None:
            parts.append(f"{self.depth_sigma:g}sigma")
        if self.targeted:
            parts.append("targeted")
        if self.adaptive:
            parts.append("adaptive" + (f"-eot{self.eot}" if self.eot else ""))
        if not get_method(self.method).surrogate:
            parts.append(f"seed{self.seed}")
        return "_".join(parts)


#: Every method name an AttackConfig accepts, the clean baseline first.
CONFIG_METHODS = ("none", *METHODS)
