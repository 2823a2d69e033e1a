"""Recorded numbers the regression tests compare against, one entry per numerics fingerprint.

A deterministic run is bit-identical only on one CPU feature set and package build
(:func:`advslam.core.provenance.numerics_fingerprint`): the same commit gave the fr1_xyz head's orb ATE 0.010541428 m
on one machine and 0.010542067 m on an AVX-512/AMX one. So a golden file keeps one entry per fingerprint. Where
this machine has an entry the test is exact (a refactor must not move a bit); where it has none the test
compares with every recorded entry within what rounding can do across machines (:func:`close_across_machines`)
and says how to record this machine's own entry.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

#: Across machines, metre-valued numbers (keys ending in ``_m``) agree to this: the tracker turns rounding
#: differences of 1e-7 m into up to ~1e-3 m over a sequence (an attacked quickstart run moved 0.46 mm).
CROSS_MACHINE_ABS_M = 1e-3
#: ... and other floats (inlier counts, rates) to this fraction (the attacked run's median inliers moved 1.4 %).
CROSS_MACHINE_REL = 0.05
#: Percentages of frames (untracked, false-tracked) to this many points.
CROSS_MACHINE_PCT = 1.0


def this_machine() -> dict:
    from advslam.core.provenance import cpu_model, cpu_numeric_flags, numerics_fingerprint

    return {"numerics": numerics_fingerprint(), "cpu_model": cpu_model(), "cpu": cpu_numeric_flags()}


def entry_for(golden: dict) -> dict | None:
    """The recorded entry of this machine's fingerprint, or None."""
    fp = this_machine()["numerics"]
    return next((e for e in golden["recorded"] if e["numerics"] == fp), None)


def record(golden: dict, values: dict) -> dict:
    """``golden`` with this machine's entry set to ``values`` (others kept, in order)."""
    entry = {**this_machine(), **values}
    kept = [e for e in golden.get("recorded", []) if e["numerics"] != entry["numerics"]]
    return {**golden, "recorded": kept + [entry]}


def close_across_machines(got, want, key: str = "") -> bool:
    """``got`` equals ``want`` up to cross-machine rounding: numbers as the module constants say (a count of
    keyframes or relocalisations within one or :data:`CROSS_MACHINE_REL`), the rest exactly (frame counts,
    names, flags)."""
    if isinstance(want, dict):
        return (isinstance(got, dict) and got.keys() == want.keys()
                and all(close_across_machines(got[k], want[k], k) for k in want))
    if isinstance(want, list):
        return (isinstance(got, list) and len(got) == len(want)
                and all(close_across_machines(g, w, key) for g, w in zip(got, want)))
    if isinstance(want, float) and isinstance(got, (int, float)):
        if math.isnan(want) or math.isnan(got):
            return math.isnan(want) and math.isnan(got)
        if key.endswith("_m"):
            return abs(got - want) <= CROSS_MACHINE_ABS_M
        if key.endswith("_pct"):
            return abs(got - want) <= CROSS_MACHINE_PCT
        return abs(got - want) <= CROSS_MACHINE_REL * abs(want) + 1e-9
    if (isinstance(want, int) and not isinstance(want, bool) and isinstance(got, int)
            and key.startswith("n_") and not key.startswith("n_frames")):
        return abs(got - want) <= max(1, CROSS_MACHINE_REL * abs(want))
    return got == want


def assert_matches(golden: dict, field: str, got, exact: Callable[[dict], bool], what: str, write: str) -> None:
    """``got`` against ``golden``: ``exact(entry)`` on this machine's entry; without one, every recorded entry's
    ``field`` within cross-machine rounding, then a warning naming ``write``, the command that records one."""
    mine = entry_for(golden)
    if mine is not None:
        assert exact(mine), (f"{what} moved on this machine (numerics {mine['numerics']}): {got} vs {mine[field]}; "
                             f"if intended, run {write}")
        return
    for entry in golden["recorded"]:
        assert close_across_machines(got, entry[field]), (
            f"{what} differ from those recorded on numerics {entry['numerics']} by more than rounding across "
            f"machines can: {got} vs {entry[field]}; if intended, run {write}")
    warnings.warn(f"no exact golden of {what} for this machine (numerics {this_machine()['numerics']}): compared "
                  f"within cross-machine rounding; record one with {write}")
