"""Trajectory evaluation through evo."""

from advslam.eval.metrics import KEYS, evaluate, evaluate_trajectories, read_tum, write_tum

__all__ = ["KEYS", "evaluate", "evaluate_trajectories", "read_tum", "write_tum"]
