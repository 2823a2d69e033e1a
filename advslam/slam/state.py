"""The tracking state machine: TRACKED or LOST per frame, from PnP inliers and the odometry's agreement.

Evidence per frame: the PnP inlier count (feature tracking), whether the dense RGB-D odometry converged
(fitness), and how far apart the two pose estimates are. Rules, in order:

1. **Strong features** (``n_inliers >= min_inliers``): TRACKED. The pose is the odometry's refinement when it
   converged and agrees with PnP (within ``max_dt`` m and ``max_dr`` deg), else PnP's own (many consistent
   inliers outvote a photometric fit that slid into a wrong basin).
2. **Weak features** (``weak_inliers <= n_inliers < min_inliers``): TRACKED only if the odometry converged and
   agrees: two weak but independent estimates that coincide. Pose: the odometry's.
3. **Odometry only** (the ablation without PnP): TRACKED if the odometry converged.
4. Otherwise **LOST**: the frame gets no pose of its own (the study's "untracked frame"), and the tracker
   relocalizes against the keyframe database from the next frame on.

``frames_since_lost`` counts consecutive LOST frames (1 on the first); on the frame that recovers it holds
how many frames were lost, and is 0 on every other tracked frame.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

logger = logging.getLogger(__name__)


class TrackingState(str, enum.Enum):
    TRACKED = "TRACKED"
    LOST = "LOST"


class PoseSource(str, enum.Enum):
    NONE = "none"
    PNP = "pnp"
    ODOMETRY = "odometry"


@dataclass(frozen=True)
class Evidence:
    n_inliers: int = 0  #: PnP inliers (0 when PnP failed or was not run)
    pnp_used: bool = True  #: False in the odometry-only ablation
    odom_ok: bool | None = None  #: None when odometry was not run
    dt: float = float("inf")  #: translation between PnP and odometry poses (m)
    dr: float = float("inf")  #: rotation between them (deg)


@dataclass(frozen=True)
class Decision:
    state: TrackingState
    source: PoseSource
    frames_since_lost: int
    recovered: bool
    reason: str


class TrackingStateMachine:
    def __init__(self, min_inliers: int = 30, weak_inliers: int = 12, max_dt: float = 0.03, max_dr: float = 2.0):
        if not 0 < weak_inliers <= min_inliers:
            raise ValueError(f"need 0 < weak_inliers ({weak_inliers}) <= min_inliers ({min_inliers})")
        self.min_inliers, self.weak_inliers = min_inliers, weak_inliers
        self.max_dt, self.max_dr = max_dt, max_dr
        self.state = TrackingState.LOST
        self.lost_run = 0
        self.ever_tracked = False

    def agree(self, ev: Evidence) -> bool:
        return bool(ev.odom_ok) and ev.dt <= self.max_dt and ev.dr <= self.max_dr

    def decide(self, ev: Evidence) -> tuple[TrackingState, PoseSource, str]:
        """The state and pose source for the evidence, without changing the machine."""
        if not ev.pnp_used:
            if ev.odom_ok:
                return TrackingState.TRACKED, PoseSource.ODOMETRY, "odometry converged"
            return TrackingState.LOST, PoseSource.NONE, "odometry did not converge"
        if ev.n_inliers >= self.min_inliers:
            if self.agree(ev):
                return TrackingState.TRACKED, PoseSource.ODOMETRY, "pnp strong, odometry agrees"
            why = "odometry off" if ev.odom_ok is None else f"odometry disagrees ({ev.dt:.3f} m, {ev.dr:.2f} deg)"
            return TrackingState.TRACKED, PoseSource.PNP, f"pnp strong, {why}"
        if ev.n_inliers >= self.weak_inliers and self.agree(ev):
            return TrackingState.TRACKED, PoseSource.ODOMETRY, "pnp weak, odometry agrees"
        return TrackingState.LOST, PoseSource.NONE, f"{ev.n_inliers} pnp inliers (< {self.min_inliers})"

    def update(self, ev: Evidence) -> Decision:
        state, source, reason = self.decide(ev)
        return self.commit(state, source, reason)

    def commit(self, state: TrackingState, source: PoseSource, reason: str) -> Decision:
        """Advance the machine to ``state`` (also used for initialisation / relocalization outcomes)."""
        recovered = False
        if state is TrackingState.LOST:
            self.lost_run += 1
            since = self.lost_run
        else:
            recovered = self.lost_run > 0 and self.ever_tracked
            since = self.lost_run if recovered else 0
            if recovered:
                logger.info("tracking recovered after %d lost frame(s) (%s)", self.lost_run, reason)
            self.lost_run = 0
            self.ever_tracked = True
        if state is TrackingState.LOST and self.state is TrackingState.TRACKED:
            logger.info("tracking lost: %s", reason)
        self.state = state
        return Decision(state, source, since, recovered, reason)
