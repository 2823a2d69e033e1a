"""Input defenses of the SLAM (issue 31): transforms applied to every RGB frame before the SLAM sees it, each with
the differentiable stand-in an adaptive attacker uses (BPDA, EOT). One registry (:mod:`.registry`); specs
compose with ``+``: ``jpeg:75+median:3``."""

from advslam.defenses.base import Defense, Pipeline
from advslam.defenses.registry import DEFENSES, defense_help, parse_defense

__all__ = ["DEFENSES", "Defense", "Pipeline", "defense_help", "parse_defense"]
