"""The defense as a stage of the SLAM's input: every frame, attacked or not, defended before the SLAM sees it."""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from advslam.data.tum import Frame
from advslam.defenses.base import Pipeline


def frame_rng(seed: int, frame_index: int) -> np.random.Generator:
    """The defender's generator for one frame of a randomised defense (the SLAM's seed and the frame)."""
    return np.random.default_rng([int(seed), int(frame_index)])


def defend_frames(frames: Iterable[Frame], pipeline: Pipeline, seed: int = 0) -> Iterator[Frame]:
    """Each frame with its RGB defended; depth and pose as they are."""
    for frame in frames:
        rng = frame_rng(seed, frame.index) if pipeline.randomized else None
        yield frame.replace(rgb=pipeline.apply(frame.rgb, rng))
