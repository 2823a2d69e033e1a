"""The hook a loop closer plugs into: what :class:`~advslam.slam.system.Slam` calls and what it applies.

The tracker calls :meth:`LoopCloser.on_keyframe` right after each keyframe insertion (the map holds the new
keyframe, no bundle adjustment is in flight) and :meth:`LoopCloser.finish` once when the run ends. Either may
return a :class:`LoopCorrection`, which the tracker applies at once, in the tracking thread. Work the closer
does in the background must be collected at these calls, never "when it is ready", so a run lands every
correction at the same frame whatever the machine's speed (the same rule as the windowed BA in
:mod:`advslam.slam.ba`), and the deterministic default stays bit-reproducible.

Keyframe culling asks two optional methods of a closer: ``protected()``, the keyframe ids it must keep
(the ends of its loops), and ``remove(kf_id)``, called for each keyframe culled from the map.

ORB-SLAM2: the keyframe queue from ``LocalMapping`` to ``LoopClosing``. Departs: the closer is called at each
insertion and its corrections land at fixed calls, instead of a thread that stops local mapping to correct.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class LoopCorrection:
    """Corrected keyframe poses (keyframe id -> T_wc) and, optionally, landmark positions (id -> world xyz).

    Landmarks not listed move rigidly with their reference keyframe (:meth:`Map.move_keyframes`), as
    ORB-SLAM2 corrects map points with their reference keyframe after a pose-graph optimisation.
    ``merges`` fuses duplicate landmarks across the loop: (kept id, removed id) pairs; ``observations`` are
    (landmark id, keyframe id, keypoint) observations to add (keypoints the loop found without a landmark).
    """

    keyframe_poses: dict[int, np.ndarray]
    landmark_positions: dict[int, np.ndarray] = field(default_factory=dict)
    merges: list[tuple[int, int]] = field(default_factory=list)
    observations: list[tuple[int, int, int]] = field(default_factory=list)
    reason: str = ""


class LoopCloser(Protocol):
    def on_keyframe(self, smap, kf) -> LoopCorrection | None:
        """A keyframe was inserted into ``smap`` (an :class:`advslam.slam.map.Map`)."""

    def finish(self, smap) -> LoopCorrection | None:
        """The run ends (e.g. a global BA); called once."""


def apply_correction(smap, corr: LoopCorrection) -> int:
    """Write ``corr`` into ``smap``; returns how many keyframes moved. Non-keyframe poses follow their keyframes
    by themselves (they are stored relative to them)."""
    # A closer may name a keyframe culled since it planned the correction: that one has nothing left to move.
    poses = {kid: T for kid, T in corr.keyframe_poses.items() if kid in smap}
    smap.move_keyframes(poses, skip=corr.landmark_positions.keys())
    for lid, P in corr.landmark_positions.items():
        if lid in smap.landmarks:
            smap.landmarks[lid].position = np.asarray(P, dtype=float).copy()
    for keep, drop in corr.merges:
        smap.merge_landmarks(keep, drop)
    for lid, kid, kp in corr.observations:
        if kid not in smap:
            continue
        kf = smap.keyframe(kid)
        if lid in smap.landmarks and kf.landmark_ids[kp] < 0:
            smap.observe(lid, kf, kp)
    smap.version += 1
    return len(poses)
