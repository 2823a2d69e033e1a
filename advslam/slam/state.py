"""The tracking state machine: TRACKED or LOST per frame, from the feature pose's inliers, its plausibility
and the dense odometry's agreement.

Evidence per frame: the inlier count of the final feature pose (after tracking the local map: projection,
guided matching, motion-only optimisation; see :mod:`advslam.slam.tracking`), the RMS reprojection error of
those inliers, how far the pose lies from the constant-velocity prediction, whether the dense RGB-D odometry
converged (fitness) and how far apart the two pose estimates are. Rules, in order:

1. **Implausible pose** (LOST, whatever the inlier count): the pose deviates from the constant-velocity
   prediction by more than ``max_motion_dt`` m or ``max_motion_dr`` deg. Over all seven handheld TUM fr1
   groundtruth trajectories (360, desk, desk2, floor, room, rpy, xyz, resampled at 30 Hz) the true deviation
   from that prediction never exceeds 1.1 cm / 2.8 deg between consecutive frames; the defaults (10 cm /
   10 deg) leave room for the tracker's own noise, which the prediction carries about three times (two
   poses in the velocity, one now): on fr1_rpy about 1 cm per pose. Checked only when there is a
   prediction (the last two frames tracked; not right after initialisation or relocalisation). Also LOST:
   an inlier RMS reprojection error above ``max_rmse_px``, counted in each keypoint's sigma (its pyramid
   level's scale factor, as ORB-SLAM2 weights observations; 1 px for the single-scale CNN front ends). The
   inlier gate is the 3-dof 95 % chi-square (7.8 sigma^2), so inliers of a true pose have about 1 sigma RMS
   per component and inliers that merely fill the gate about 1.25; the default 1.5 only catches fits whose
   inliers sit at the gate's edge, e.g. a pose that slid into a wrong basin.
2. **Strong features** (``n_inliers >= min_inliers``, ORB-SLAM2's 30; ``reloc_inliers``, its 50, while
   ``recently_relocalized``: for about a second after a relocalisation): TRACKED. The pose is the odometry's
   refinement when it converged and agrees with the features (within ``max_dt`` m and ``max_dr`` deg), else
   the features' own (many consistent inliers outvote a photometric fit that slid into a wrong basin).
3. **Weak features** (``weak_inliers <= n_inliers`` below the strong bar): TRACKED only if the odometry
   converged and agrees: two weak but independent estimates that coincide. Weak features and a disagreeing
   (or absent) odometry: LOST.
4. **Odometry only** (the ablation without features): TRACKED if the odometry converged.
5. Otherwise **LOST**: the frame gets no pose of its own (the study's "untracked frame"), and the tracker
   relocalizes against the whole keyframe database from the next frame on (the ``vo`` profile only resumes
   against its last keyframe).

``frames_since_lost`` counts consecutive LOST frames (1 on the first); on the frame that recovers it holds
how many frames were lost, and is 0 on every other tracked frame.

ORB-SLAM2: ``Tracking``'s states and its 30 / 50 inlier bars. Departs: the plausibility rules (distance from the
motion model, reprojection RMS) and the dense odometry's vote have no ORB-SLAM2 counterpart.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

logger = logging.getLogger(__name__)


#: The reason frames.csv gives a frame that (re)initialises the map: it estimates no pose (0 PnP inliers).
MAP_INITIALISED = "map initialised"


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
    motion_dt: float = float("nan")  #: translation between the feature pose and the motion model's (m); NaN: none
    motion_dr: float = float("nan")  #: rotation between them (deg)
    rmse_px: float = float("nan")  #: RMS reprojection error of the feature pose's inliers (px)
    recently_relocalized: bool = False  #: within ``reloc_frames`` of a relocalisation: the stricter inlier bar


@dataclass(frozen=True)
class Decision:
    state: TrackingState
    source: PoseSource
    frames_since_lost: int
    recovered: bool
    reason: str


class TrackingStateMachine:
    def __init__(self, min_inliers: int = 30, weak_inliers: int = 12, max_dt: float = 0.03, max_dr: float = 2.0,
                 reloc_inliers: int = 50, max_motion_dt: float = 0.10, max_motion_dr: float = 10.0,
                 max_rmse_px: float = 1.5):
        if not 0 < weak_inliers <= min_inliers <= reloc_inliers:
            raise ValueError(f"need 0 < weak_inliers ({weak_inliers}) <= min_inliers ({min_inliers}) "
                             f"<= reloc_inliers ({reloc_inliers})")
        self.min_inliers, self.weak_inliers, self.reloc_inliers = min_inliers, weak_inliers, reloc_inliers
        self.max_dt, self.max_dr = max_dt, max_dr
        self.max_motion_dt, self.max_motion_dr, self.max_rmse_px = max_motion_dt, max_motion_dr, max_rmse_px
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
        if ev.motion_dt > self.max_motion_dt or ev.motion_dr > self.max_motion_dr:  # NaN compares False
            return (TrackingState.LOST, PoseSource.NONE, f"implausible motion: {ev.motion_dt:.3f} m / "
                    f"{ev.motion_dr:.1f} deg from the motion model's prediction")
        if ev.rmse_px > self.max_rmse_px:
            return TrackingState.LOST, PoseSource.NONE, f"reprojection RMSE {ev.rmse_px:.2f} px of the inliers"
        strong = self.reloc_inliers if ev.recently_relocalized else self.min_inliers
        if ev.n_inliers >= strong:
            if self.agree(ev):
                return TrackingState.TRACKED, PoseSource.ODOMETRY, "pnp strong, odometry agrees"
            why = "odometry off" if ev.odom_ok is None else f"odometry disagrees ({ev.dt:.3f} m, {ev.dr:.2f} deg)"
            return TrackingState.TRACKED, PoseSource.PNP, f"pnp strong, {why}"
        if ev.n_inliers >= self.weak_inliers and self.agree(ev):
            return TrackingState.TRACKED, PoseSource.ODOMETRY, "pnp weak, odometry agrees"
        why = "odometry disagrees" if ev.odom_ok else "no agreeing odometry"
        if ev.n_inliers < self.weak_inliers:
            why = f"< {self.weak_inliers} even for a weak track"
        return TrackingState.LOST, PoseSource.NONE, f"{ev.n_inliers} feature inliers (< {strong}; {why})"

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
