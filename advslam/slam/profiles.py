"""SLAM back-end profiles: which parts of the pipeline a run uses, so the study can attack different back ends.

A profile sets the defaults of :class:`~advslam.slam.config.SlamConfig`'s switches; a switch given
explicitly (the ablations, e.g. ``use_ba=False``) overrides it. This registry is the one owner of the names
(the CLI's ``--profile`` choices come from it).

- ``full``: tracking against the local map, Open3D dense refinement, windowed BA, relocalisation over the
  whole keyframe database, and loop closure when a loop closer is plugged in (the default);
- ``orbslam2``: the same without the dense refinement, features only: the study's GCN-SLAM class
  (GCNv2 features inside ORB-SLAM2's back end);
- ``vo``: frame-to-keyframe tracking (the reference keyframe's landmarks only, PnP-RANSAC, dense refinement),
  no BA, no loop closure and no relocalisation: after a loss it only resumes against the last keyframe.
  The fragile end of the scale.

:data:`ABLATION` is the ladder issue 10 asks to measure (``benchmarks/slam_accuracy.py --ablation``): from
the dense odometry alone, one part added a step, up to ``full``.
"""

from __future__ import annotations

#: profile -> switch defaults. Every profile names every switch, so that a profile means the same whatever
#: the dataclass defaults are.
PROFILES: dict[str, dict[str, bool]] = {
    "full": dict(use_local_map=True, use_odometry=True, use_ba=True, use_relocalization=True,
                 use_loop_closure=True),
    "orbslam2": dict(use_local_map=True, use_odometry=False, use_ba=True, use_relocalization=True,
                     use_loop_closure=True),
    "vo": dict(use_local_map=False, use_odometry=True, use_ba=False, use_relocalization=False,
               use_loop_closure=False),
}
SWITCHES = tuple(PROFILES["full"])


def _ladder(start: dict[str, bool], *steps: tuple[str, dict[str, bool]]) -> dict[str, dict[str, bool]]:
    """Each step's switches: the step before's, updated by what the step adds."""
    out, cur = {}, dict(start)
    for name, adds in steps:
        cur = {**cur, **adds}
        out[name] = cur
    return out


#: The ablation ladder, each step one part more than the one before: step -> every switch (``use_pnp``
#: included, which no profile turns off). Relocalisation joins with the local map, as both are ORB-SLAM2's
#: Tracking against the map; the last step is the ``full`` profile.
ABLATION: dict[str, dict[str, bool]] = _ladder(
    dict(use_pnp=False, use_odometry=True, use_ba=False, use_local_map=False, use_relocalization=False,
         use_loop_closure=False),
    ("odometry", {}),
    ("pnp", dict(use_pnp=True, use_odometry=False)),
    ("pnp+odometry", dict(use_odometry=True)),
    ("+ba", dict(use_ba=True)),
    ("+local_map", dict(use_local_map=True, use_relocalization=True)),
    ("+loop_closure", dict(use_loop_closure=True)),
)
