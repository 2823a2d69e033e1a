"""advslam: black-box adversarial attacks on CNN-based RGB-D SLAM, reproducibly."""

__version__ = "0.1.0"
