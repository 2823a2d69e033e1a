"""The per-frame perturber of an attacked run: a clean frame plus a schedule decision -> the frame SLAM sees.

Gradient methods draw their perturbations from the :class:`~advslam.attacks.bank.PerturbationBank` (computed
once, reused by every run); the noise control goes through the same ``bank.perturbation`` call path without a
surrogate, so both kinds of perturbation are made in one place.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from advslam.attacks.apply import apply_perturbation, image_distance, perturbation_stats
from advslam.attacks.config import AttackConfig
from advslam.data.tum import Frame


class Perturber:
    """Turns a clean frame plus a schedule decision into the frame SLAM sees, with per-frame statistics."""

    def __init__(self, attack: AttackConfig, device: str = "cpu", defense: str | None = None):
        """``defense``: the SLAM's input defense, which an ``adaptive`` attack differentiates through."""
        from advslam.attacks.bank import PerturbationBank

        self.attack = attack
        surrogate = None
        if attack.needs_surrogate:
            from advslam.attacks.surrogates import load_surrogate

            surrogate = load_surrogate(attack.surrogate, resolution=attack.resolution, device=device)
            if attack.adaptive:
                from advslam.defenses import parse_defense
                from advslam.defenses.adaptive import DefendedSurrogate

                pipeline = parse_defense(defense)
                if pipeline is None:
                    from advslam.errors import ConfigError

                    raise ConfigError("an adaptive attack differentiates through the SLAM's defense, and this SLAM "
                                      "has none: give --defense SPEC (SlamConfig.defense) or drop --adaptive")
                surrogate = DefendedSurrogate(surrogate, pipeline, attack.eot, attack.seed).to(device).eval()
        self.bank = PerturbationBank(surrogate, device=device) if surrogate is not None else None
        #: the query attacker and what it queries (Slam.probe, bound by the run once the SLAM exists)
        self._query, self.probe, self.queries_used = None, None, 0
        if attack.method == "square":
            from advslam.attacks.query import SquareAttack

            if defense is not None:
                from advslam.errors import ConfigError

                raise ConfigError("the square query attack does not yet probe through an input defense; drop "
                                  f"--defense {defense!r} or use another attack")
            self._query = SquareAttack(attack.eps, attack.queries)
        #: a universal run's delta, read and verified once: every frame of the run gets this one
        self._fixed = None
        if attack.method == "universal":
            from advslam.attacks.universal import FixedPerturbation

            self._fixed = FixedPerturbation(attack.eps, attack.perturbation)
        self._options = attack.attack_options()
        #: (delta, bank key) of the last attacked frame: where a warm-started PGD starts the next one
        self._warm: tuple[np.ndarray, str] | None = None

    @property
    def gradients(self) -> int:
        """Gradient evaluations this run needed (0 when every perturbation came from the bank)."""
        return int(self.bank.stats["gradients"]) if self.bank is not None else 0

    def delta(self, image: np.ndarray, index: int) -> np.ndarray:
        """The perturbation (float32 HxWx3 in [-eps, eps]) for an 8-bit 3-channel image."""
        from advslam.attacks.bank import PerturbationBank

        a = self.attack
        if self._fixed is not None:
            return self._fixed(image)
        if a.warm_start:
            self._warm = self.bank.entry(image, a.method, a.eps, targeted=a.targeted, frame_index=index, seed=a.seed,
                                         init=self._warm, **self._options)
            return self._warm[0]
        source = self.bank.perturbation if self.bank is not None else PerturbationBank.surrogate_free
        return source(image, a.method, a.eps, targeted=a.targeted, frame_index=index, seed=a.seed,
                      **self._options)

    @property
    def gradient_s(self) -> float:
        """Seconds this run's bank spent in the surrogate (forward and backward passes)."""
        return float(self.bank.stats["gradient_s"]) if self.bank is not None else 0.0

    def __call__(self, frame: Frame, mask: np.ndarray | None) -> tuple[Frame, dict]:
        """The attacked frame and its statistics; ``t_attack_s`` is the wall time it took (gradient included)."""
        t0 = time.perf_counter()
        a = self.attack
        rgb, depth = frame.rgb, frame.depth
        stats: dict[str, Any] = {}
        if a.modality in ("rgb", "rgbd") and self._query is not None:
            if self.probe is None:
                from advslam.errors import AttackError

                raise AttackError("the square query attack needs the SLAM to query: bind Perturber.probe "
                                  "(run_experiment does)")
            from advslam.attacks.seeds import frame_seed

            delta = self._query(frame.rgb, frame_seed(a.seed, frame.index),
                                lambda img: self.probe(frame.replace(rgb=img, recorded=False)))
            self.queries_used += self._query.last["queries_used"]
            stats["queries"] = self._query.last["queries_used"]
            rgb = apply_perturbation(frame.rgb, delta, mask)
            stats.update(image_distance(frame.rgb, rgb))
        elif a.modality in ("rgb", "rgbd"):
            delta = self.delta(frame.rgb, frame.index)
            rgb = apply_perturbation(frame.rgb, delta, mask)
            stats.update(image_distance(frame.rgb, rgb))
            ps = perturbation_stats(delta, a.eps)
            stats["grey_rel_eps"] = ps["grey_rel_eps"]
            stats["channel_sign_agreement"] = ps["channel_sign_agreement"]
        if a.modality in ("depth", "rgbd"):
            from advslam.attacks.depth import attack_depth

            depth, dstats = attack_depth(frame.depth, lambda img: self.delta(img, frame.index), a.eps, mask,
                                         sigma_k=a.depth_sigma)
            stats.update({f"depth_{k}": v for k, v in dstats.items()})
        stats["t_attack_s"] = time.perf_counter() - t0
        return frame.replace(rgb=rgb, depth=depth), stats
