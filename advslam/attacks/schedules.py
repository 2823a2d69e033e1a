"""Attack schedules: decide online, frame by frame, whether (and where) the attacker perturbs a frame.

The attacker sees each clean frame before SLAM does (:meth:`Schedule.decide`) and, for the time-adaptive
schedule, how long SLAM took on the frames it already processed (:meth:`Schedule.observe`). Schedules of
the study:

- ``all``: every frame (All-frames).
- ``rate``: every n-th frame, F = 1/n in {1, 1/2, ..., 1/7} (Frame-rate), offset by ``phase``.
- ``time``: frame i when SLAM's processing time of frame i-1 exceeded the average of its processing times
  of the frames before, since the map was initialised (Time-Adaptive). ``signal="work"`` uses the SLAM log's deterministic work count
  instead of wall-clock seconds, so that a run can be reproduced exactly.
- ``spatial``: only the pixels inside the boxes an object detector finds on the clean frame
  (Spatially-Adaptive); frames without boxes are not attacked.

Their controls (beyond the study): ``random`` attacks exactly ``count`` random frames (beside ``time``, at its
attacked count); ``spatial-random`` attacks each frame's box mask moved to a random place (beside ``spatial``,
the same pixel count).

Every schedule records the frames it attacked in ``schedule.attacked`` for the run log.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from advslam.errors import ConfigError

logger = logging.getLogger(__name__)

SIGNALS = ("wall", "work")
#: How far F may be from 1/n and still count as 1/n (F = 0.333 is 1/3; F = 0.4 is rejected).
RATE_REL_TOL = 0.02


@dataclass
class Decision:
    """Whether to attack a frame, and where: ``mask`` is an HxW bool array, None = the whole frame."""

    attack: bool
    mask: np.ndarray | None = None


class Schedule:
    """Base schedule: subclasses implement :meth:`_decide`; :meth:`decide` keeps ``attacked``."""

    name: str = "base"
    #: decides frame i from SLAM's record of frame i-1 (:meth:`observe`): the run must then not read frame i
    #: before frame i-1 is tracked, so its front end cannot run a frame ahead (``track(..., prefetch=False)``)
    reacts: bool = False

    def __init__(self) -> None:
        self.attacked: list[int] = []

    def decide(self, index: int, frame) -> Decision:
        """The decision for frame ``index`` (``frame``: the clean :class:`advslam.data.tum.Frame`)."""
        d = self._decide(index, frame)
        if d.attack:
            self.attacked.append(index)
        return d

    def _decide(self, index: int, frame) -> Decision:
        raise NotImplementedError

    def observe(self, index: int, record) -> None:
        """SLAM finished frame ``index``; ``record`` has ``t_total`` (wall seconds) and ``work`` (int)."""

    def params(self) -> dict[str, Any]:
        """The schedule's parameters, for run logs and cache keys."""
        return {"name": self.name}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items() if k != "name")
        return f"{type(self).__name__}({args})"


class AllFrames(Schedule):
    name = "all"

    def _decide(self, index: int, frame) -> Decision:
        return Decision(True)


def parse_rate(rate: float | str | Fraction) -> int:
    """The period n of an attack rate F = 1/n, given as ``1/3``, ``"1/3"``, ``0.333`` or ``"0.5"``."""
    try:
        f = float(Fraction(rate.strip())) if isinstance(rate, str) else float(rate)
    except (ValueError, ZeroDivisionError, TypeError):
        raise ConfigError(f"attack rate {rate!r} is not a number; give F = 1/n, e.g. 1, 1/2 or 0.25") from None
    if not (0.0 < f <= 1.0) or not math.isfinite(f):
        raise ConfigError(f"attack rate F={rate!r} is outside (0, 1]; the study uses F = 1, 1/2, ..., 1/7")
    n = round(1.0 / f)
    if not math.isclose(f, 1.0 / n, rel_tol=RATE_REL_TOL):
        raise ConfigError(f"attack rate F={rate!r} is not 1/n for a whole n (nearest: 1/{n}); the rate "
                          "schedule attacks every n-th frame, so give F = 1, 1/2, ..., 1/7")
    return n


class FrameRate(Schedule):
    """Attack frame i iff ``(i - phase) % n == 0`` for F = 1/n."""

    name = "rate"

    def __init__(self, rate: float | str, phase: int = 0) -> None:
        super().__init__()
        self.period = parse_rate(rate)
        if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)):
            raise ConfigError(f"phase={phase!r} must be a whole number of frames")
        self.phase = int(phase)
        self.rate = rate

    def _decide(self, index: int, frame) -> Decision:
        return Decision((index - self.phase) % self.period == 0)

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "rate": f"1/{self.period}", "phase": self.phase}


def _signal_value(record, signal: str) -> float:
    key = "t_total" if signal == "wall" else "work"
    try:
        value = record[key] if isinstance(record, Mapping) else getattr(record, key)
    except (KeyError, AttributeError):
        raise ConfigError(f"time-adaptive schedule with signal={signal!r} needs a record with {key!r}; "
                          f"got {type(record).__name__} {record!r}") from None
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"time-adaptive schedule: record {key}={value} is not finite")
    return value


class TimeAdaptive(Schedule):
    """Attack frame i iff SLAM's time on frame i-1 exceeded the mean of its times on the frames before.

    The reference is the mean over the observed frames before i-1 since the map was initialised: all of them by
    default (``window=None``, the cumulative moving average), or the last ``window`` ones. The study compares
    the previous frame's processing time to "the moving average of the processing times of the previous
    frames" without naming a window, so the default takes all previous frames, which adds no free parameter.

    Initialisation frames are left out. The map counts as initialised at the tracker's second keyframe
    (``record.keyframe``): frame 0 makes the first keyframe without any tracking (work 0, no matching), and until
    the next keyframe the tracker matches against a map of one keyframe that is still filling, so those times
    measure the start-up, not the load the attacker compares against. A cumulative mean starting at frame 0's
    zero work stays below every later frame and attacks almost all of them. Frames up to the second keyframe
    are neither averaged nor attacked, nor is the frame after it (nothing yet to compare with), nor a frame
    whose predecessor was never observed. :attr:`reference` keeps the mean each decision compared against.
    """

    name = "time"
    reacts = True

    def __init__(self, window: int | None = None, signal: str = "work") -> None:
        super().__init__()
        if window is not None and (isinstance(window, bool) or not isinstance(window, (int, np.integer))
                                   or window < 1):
            raise ConfigError(f"time-adaptive window={window!r} must be a positive whole number of frames "
                              "or None (average over all previous frames)")
        if signal not in SIGNALS:
            raise ConfigError(f"time-adaptive signal={signal!r} is not one of {', '.join(SIGNALS)} "
                              "('wall': record.t_total seconds, 'work': record.work, reproducible)")
        self.window = None if window is None else int(window)
        self.signal = signal
        #: Observed frame indices (sorted) and their signal values.
        self.indices: list[int] = []
        self.values: list[float] = []
        #: Indices of the keyframes observed (sorted); the second one initialises the map.
        self.keyframes: list[int] = []
        #: Frame index -> the moving average its decision compared frame i-1's value with.
        self.reference: dict[int, float] = {}

    @property
    def initialised_at(self) -> int | None:
        """The frame at which the map counts as initialised (the second keyframe), None before."""
        return self.keyframes[1] if len(self.keyframes) > 1 else None

    def observe(self, index: int, record) -> None:
        value = _signal_value(record, self.signal)
        try:
            keyframe = record["keyframe"] if isinstance(record, Mapping) else record.keyframe
        except (KeyError, AttributeError):
            raise ConfigError("time-adaptive schedule needs a record with 'keyframe' (the map's initialisation "
                              f"is its second keyframe); got {type(record).__name__} {record!r}") from None
        if bool(int(keyframe)) and int(index) not in self.keyframes:
            bisect.insort(self.keyframes, int(index))
        k = bisect.bisect_left(self.indices, int(index))
        if k < len(self.indices) and self.indices[k] == index:  # observed again: the latest one counts
            self.values[k] = value
        else:
            self.indices.insert(k, int(index))
            self.values.insert(k, value)

    def _decide(self, index: int, frame) -> Decision:
        start = self.initialised_at
        k = bisect.bisect_left(self.indices, index - 1)
        if start is None or k == len(self.indices) or self.indices[k] != index - 1:
            return Decision(False)
        first = bisect.bisect_left(self.indices, start)
        last, before = self.values[k], self.values[first:k]
        if self.window is not None:
            before = before[-self.window:]
        if not before:
            return Decision(False)
        self.reference[index] = float(np.mean(before))
        return Decision(last > self.reference[index])

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "window": self.window, "signal": self.signal}


class SpatiallyAdaptive(Schedule):
    """Attack only the pixels inside the boxes a detector finds on the clean frame; no boxes, no attack.

    ``detector`` is an :class:`advslam.detect.base.Detector`, a detector spec for
    :func:`advslam.detect.load_detector`, or any object with ``detect(rgb) -> list of objects with .box``.
    """

    name = "spatial"

    def __init__(self, detector=None) -> None:
        super().__init__()
        if detector is None:
            raise ConfigError("the spatial schedule needs a detector (e.g. --detector "
                              "darknet:yolov4.cfg:yolov4.weights, onnx:FastestDet.onnx or oracle)")
        if isinstance(detector, str):
            from advslam.detect import load_detector

            detector = load_detector(detector)
        if not callable(getattr(detector, "detect", None)):
            raise ConfigError(f"spatial schedule: detector {detector!r} has no detect(rgb) method")
        self.detector = detector
        #: Boxes found per decided frame index, for the run log.
        self.detections: dict[int, list] = {}

    def _decide(self, index: int, frame) -> Decision:
        from advslam.detect.stats import boxes_mask

        detect_frame = getattr(self.detector, "detect_frame", None)
        dets = list(detect_frame(frame) if callable(detect_frame) else self.detector.detect(frame.rgb))
        self.detections[index] = dets
        if not dets:
            return Decision(False)
        mask = boxes_mask(dets, frame.rgb.shape)
        return Decision(bool(mask.any()), mask)

    def params(self) -> dict[str, Any]:
        p = getattr(self.detector, "params", None)
        return {"name": self.name, "detector": p() if callable(p) else repr(self.detector)}


class RandomFrames(Schedule):
    """The control of the time-adaptive schedule: exactly ``count`` frames, drawn uniformly (seeded) from the
    frames that schedule could attack (all but the first ``first``), so an attack's effect can be told from
    the effect of attacking that many frames at all."""

    name = "random"
    needs_length = True

    def __init__(self, count: int | None = None, n_frames: int | None = None, seed: int = 0,
                 first: int = 2) -> None:
        super().__init__()
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
            raise ConfigError(f"random schedule: count={count!r} must be a whole number of frames >= 0 (e.g. "
                              "the number of frames the time-adaptive run attacked)")
        if n_frames is None:
            raise ConfigError("random schedule: the sequence length is unknown (run it through run_experiment)")
        eligible = max(int(n_frames) - first, 0)
        if count > eligible:
            raise ConfigError(f"random schedule: count={count} frames, but only {eligible} of the {n_frames} "
                              f"frames can be attacked (the first {first} never are)")
        rng = np.random.default_rng([int(seed), 0x5eed])
        self.chosen = frozenset(int(i) for i in first + rng.choice(eligible, size=int(count), replace=False))
        self.count, self.seed, self.n_frames = int(count), int(seed), int(n_frames)

    def _decide(self, index: int, frame) -> Decision:
        return Decision(index in self.chosen)

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "count": self.count, "seed": self.seed, "n_frames": self.n_frames}


class ShiftedBoxes(SpatiallyAdaptive):
    """The control of the spatial schedule: each frame's box mask moved to a random place (a seeded cyclic
    shift), so exactly as many pixels are attacked, in the same shapes, but not where the objects are."""

    name = "spatial-random"

    def __init__(self, detector=None, seed: int = 0) -> None:
        super().__init__(detector)
        self.seed = int(seed)

    def _decide(self, index: int, frame) -> Decision:
        from advslam.attacks.seeds import frame_seed

        d = super()._decide(index, frame)
        if d.mask is None:
            return d
        h, w = d.mask.shape
        rng = np.random.default_rng(frame_seed(self.seed, index))
        return Decision(d.attack, np.roll(d.mask, (int(rng.integers(h)), int(rng.integers(w))), axis=(0, 1)))

    def params(self) -> dict[str, Any]:
        return {**super().params(), "seed": self.seed}


#: Every schedule by name, and the options each takes. A new schedule is one class plus one line here.
SCHEDULES: dict[str, tuple[type[Schedule], tuple[str, ...]]] = {
    "all": (AllFrames, ()),
    "rate": (FrameRate, ("rate", "phase")),
    "time": (TimeAdaptive, ("window", "signal")),
    "spatial": (SpatiallyAdaptive, ("detector",)),
    "random": (RandomFrames, ("count", "seed")),
    "spatial-random": (ShiftedBoxes, ("detector", "seed")),
}


def schedule_options(name: str) -> tuple[str, ...]:
    """The options schedule ``name`` takes (ConfigError for an unknown name)."""
    if name not in SCHEDULES:
        raise ConfigError(f"unknown attack schedule {name!r}; choose one of {', '.join(SCHEDULES)}")
    return SCHEDULES[name][1]


def make_schedule(name: str, *, n_frames: int | None = None, **options) -> Schedule:
    """A fresh schedule by name (see :data:`SCHEDULES`); options left out or ``None`` take the class defaults.

    An option the named schedule does not take is an error (``rate`` given to ``all`` would silently do
    nothing otherwise). ``n_frames``, the sequence length, reaches the schedules that need it.
    """
    allowed = schedule_options(name)
    given = {k: v for k, v in options.items() if v is not None}
    unused = sorted(set(given) - set(allowed))
    if unused:
        raise ConfigError(f"the {name!r} schedule takes {', '.join(allowed) or 'no options'}; "
                          f"{', '.join(f'{k}={given[k]!r}' for k in unused)} would be ignored: remove it or pick "
                          "the schedule that uses it")
    if name == "rate" and "rate" not in given:
        raise ConfigError("the rate schedule needs rate=F (F = 1, 1/2, ..., 1/7)")
    cls = SCHEDULES[name][0]
    if getattr(cls, "needs_length", False):
        given["n_frames"] = n_frames
    s = cls(**given)
    logger.debug("schedule %r", s)
    return s
