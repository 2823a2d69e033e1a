"""How well the standard ATE's alignment is conditioned on a sequence, for one or more trajectories.

    python benchmarks/ate_alignment.py GROUNDTRUTH EST [EST ...] [--max-diff 0.02]

The TUM ATE (``evo_ape tum GT EST -a``) aligns the estimate to the groundtruth by the rigid motion that best
fits the *positions* (Umeyama), and reports what is left. On a sequence whose camera turns in place (fr1_rpy)
the positions span a few decimetres, so that fit has a rotation to spare: it may turn the whole estimate
away from the groundtruth's orientations to shave the position error. This prints, per trajectory, on the
frames it shares with the groundtruth (evo's association within ``--max-diff`` seconds; by default the
tolerance ``metrics.json`` uses, :data:`advslam.eval.metrics.MAX_DIFF`):

- ``ate_rmse_se3_m``: the standard ATE (what ``metrics.json`` holds);
- ``orientation_after_ate_deg``: the mean angle between each aligned orientation and the groundtruth's. A
  tracker's own orientation error is a degree or two; much more means the position fit spent its rotation;
- ``ate_orientation_aligned_m``: the position RMSE when the alignment's rotation is fitted to the
  orientations instead (the chordal mean of ``R_gt R_est^T``; no evo function aligns by orientation), its
  translation then to the positions; ``orientation_aligned_deg``: the orientation error left by it;
- ``rpe_frame_mm`` / ``rpe_frame_deg``: evo's RPE between consecutive associated frames, mean (no alignment
  at all; a trajectory that skipped frames has longer steps).

Give a peer's trajectory (``../shared/data/tum/reference/rgbdslam/``) after ours to compare both over the same
stretch of the sequence: every trajectory is cut to the time span of the first one given (each keeps its own
timestamps) (a head's groundtruth runs on past
its last frame, and a peer's trajectory covers the whole sequence). Prints one line per trajectory and, as
its LAST line, one JSON object ``{EST path: {metric: value}}``.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from advslam.eval.metrics import MAX_DIFF


def _angles_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """(N,) angle of ``R_a[i]^T R_b[i]`` in degrees."""
    tr = np.einsum("nji,nji->n", R_a, R_b)  # trace(R_a^T R_b)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))


def orientation_alignment(R_gt: np.ndarray, R_est: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum ||R_gt[i] - R R_est[i]||_F^2 (chordal mean of R_gt R_est^T, via SVD)."""
    M = np.einsum("nij,nkj->ik", R_gt, R_est)
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def conditioning(gt_path: str, est_path: str, max_diff: float = MAX_DIFF,
                 span: tuple[float, float] | None = None) -> dict:
    """The metrics above for one trajectory, on its frames within ``span`` (seconds; None: all)."""
    import copy

    from evo.core import metrics, sync
    from evo.tools import file_interface

    gt = file_interface.read_tum_trajectory_file(gt_path)
    est = file_interface.read_tum_trajectory_file(est_path)
    if span is not None:
        est.reduce_to_time_range(span[0] - max_diff, span[1] + max_diff)
    gt, est = sync.associate_trajectories(gt, est, max_diff=max_diff)
    rpe = {}
    for key, rel in (("rpe_frame_mm", metrics.PoseRelation.translation_part),
                     ("rpe_frame_deg", metrics.PoseRelation.rotation_angle_deg)):
        m = metrics.RPE(rel, delta=1, delta_unit=metrics.Unit.frames)
        m.process_data((gt, est))
        rpe[key] = float(m.get_statistic(metrics.StatisticsType.mean)) * (1000 if key.endswith("mm") else 1)
    G, E = np.array(gt.poses_se3), np.array(est.poses_se3)

    aligned = copy.deepcopy(est)
    aligned.align(gt, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((gt, aligned))
    A = np.array(aligned.poses_se3)

    R = orientation_alignment(G[:, :3, :3], E[:, :3, :3])
    p = E[:, :3, 3] @ R.T
    p += (G[:, :3, 3] - p).mean(axis=0)
    return {
        "frames": len(G),
        "ate_rmse_se3_m": float(ape.get_statistic(metrics.StatisticsType.rmse)),
        "orientation_after_ate_deg": float(_angles_deg(A[:, :3, :3], G[:, :3, :3]).mean()),
        "ate_orientation_aligned_m": float(np.sqrt(((p - G[:, :3, 3]) ** 2).sum(axis=1).mean())),
        "orientation_aligned_deg": float(_angles_deg(np.einsum("ij,njk->nik", R, E[:, :3, :3]),
                                                     G[:, :3, :3]).mean()),
        **rpe,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("groundtruth")
    ap.add_argument("estimates", nargs="+")
    ap.add_argument("--max-diff", type=float, default=MAX_DIFF,
                    help="association tolerance, s (default %(default)s, as metrics.json)")
    args = ap.parse_args(argv)
    from evo.tools import file_interface

    first = file_interface.read_tum_trajectory_file(args.estimates[0]).timestamps
    out = {}
    for path in args.estimates:
        out[path] = m = conditioning(args.groundtruth, path, args.max_diff, (first[0], first[-1]))
        print(f"{path}: " + " ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in m.items()),
              flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
