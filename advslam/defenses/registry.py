"""The spec parser over the defenses' registry (:data:`~advslam.defenses.base.DEFENSES`): ``jpeg:75+median:3``."""

from __future__ import annotations

import advslam.defenses.filters  # noqa: F401  (its classes register themselves)
from advslam.defenses.base import DEFENSES, Pipeline
from advslam.errors import ConfigError


def defense_help() -> str:
    """``name:PARAM`` for every defense, for a CLI's help and an error's choices."""
    return ", ".join(f"{name}:{cls.param_help.split(':')[0].split()[0]}" for name, cls in DEFENSES.items())


def parse_defense(spec: str | None) -> Pipeline | None:
    """The pipeline a spec names (None or "" or "none": no defense); a bad spec is one ConfigError naming it, the
    stage at fault and the choices."""
    if spec is None or spec in ("", "none"):
        return None
    stages = []
    for part in str(spec).split("+"):
        name, _, value = part.partition(":")
        if name not in DEFENSES:
            raise ConfigError(f"defense {spec!r}: unknown stage {name!r}; choose from {defense_help()}, joined "
                              "with + (e.g. jpeg:75+median:3)")
        cls = DEFENSES[name]
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"defense {spec!r}: stage {part!r} needs {name}:{cls.param_help}") from None
        try:
            stages.append(cls(number))
        except ConfigError as exc:
            raise ConfigError(f"defense {spec!r}: {exc}") from None
    return Pipeline(tuple(stages))
