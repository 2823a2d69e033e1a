"""Datasets: TUM RGB-D sequences, their download, and the synthetic sequence."""

from advslam.data.camera import CAMERAS, Camera, camera_for
from advslam.data.tum import Frame, TumSequence, read_groundtruth

__all__ = ["CAMERAS", "Camera", "camera_for", "Frame", "TumSequence", "read_groundtruth"]
