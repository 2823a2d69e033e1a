"""Windowed bundle adjustment over the latest keyframes and their landmarks, with GTSAM.

Each observation is one ``GenericStereoFactor3D``: the keypoint plus a virtual right-camera coordinate
``u_R = u_L - bf / z`` from its depth, which is how ORB-SLAM2 puts RGB-D depth into a reprojection error
(one residual for the pixel, one that is in effect inverse depth). The loss is Huber. The oldest keyframe of
the window is held fixed for gauge; keyframes outside the window are left out.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from advslam.data.camera import Camera
from advslam.slam.geometry import project
from advslam.slam.map import Map

logger = logging.getLogger(__name__)

#: Virtual stereo baseline times fx (pixels x metres): ORB-SLAM2's value for the TUM Freiburg Kinects.
BF = 40.0


@dataclass
class BAStats:
    n_keyframes: int
    n_landmarks: int
    n_factors: int
    iterations: int
    error_before: float
    error_after: float
    n_outliers: int


def bundle_adjust(smap: Map, camera: Camera, window: int = 10, sigma_px: float = 1.0, huber_k: float = 1.345,
                  max_iterations: int = 10, outlier_px: float = 4.0, min_obs: int = 2,
                  max_landmarks: int = 500) -> BAStats | None:
    """Refine the last ``window`` keyframes' poses and their landmarks in place; None when too few.

    At most ``max_landmarks`` landmarks take part, those seen by most window keyframes first: a few hundred
    well-observed points fix the poses as well as thousands do, at a fraction of the cost.
    """
    import gtsam
    from gtsam.symbol_shorthand import L, X

    kfs = smap.keyframes[-window:]
    if len(kfs) < 2:
        return None
    in_window = {kf.id for kf in kfs}
    lids = set()
    for kf in kfs:
        lids.update(int(x) for x in kf.landmark_ids[kf.landmark_ids >= 0])
    # Only landmarks seen twice in the window constrain poses; the rest would just fit themselves.
    n_obs = {i: sum(k in in_window for k in smap.landmarks[i].observations) for i in lids}
    chosen = sorted((i for i in lids if n_obs[i] >= min_obs), key=lambda i: (-n_obs[i], i))[:max_landmarks]
    lms = [smap.landmarks[i] for i in sorted(chosen)]
    if not lms:
        return None

    K = gtsam.Cal3_S2Stereo(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, BF / camera.fx)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                                           gtsam.noiseModel.Isotropic.Sigma(3, sigma_px))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for kf in kfs:
        values.insert(X(kf.id), gtsam.Pose3(kf.T_wc))
    oldest = kfs[0]
    graph.add(gtsam.NonlinearEqualityPose3(X(oldest.id), gtsam.Pose3(oldest.T_wc)))
    obs_list = []
    for lm in lms:
        values.insert(L(lm.id), lm.position.astype(float))
        for kid, kp in lm.observations.items():
            if kid not in in_window:
                continue
            kf = smap.keyframes[kid]
            u, v = kf.uv[kp]
            z = kf.z[kp]
            if z <= 0:
                continue  # a keypoint without depth: no right coordinate (monocular factor omitted)
            graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u, u - BF / z, v), noise, X(kid), L(lm.id), K))
            obs_list.append((lm.id, kid, kp))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-4)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    e0 = graph.error(values)
    result = opt.optimize()
    e1 = graph.error(result)

    for kf in kfs[1:]:
        kf.T_wc = result.atPose3(X(kf.id)).matrix()
    for lm in lms:
        lm.position = np.asarray(result.atPoint3(L(lm.id)), float)

    # Drop observations the optimum still cannot explain (mismatches that survived RANSAC), per keyframe.
    n_out = 0
    by_kf: dict[int, list[tuple[int, int]]] = {}
    for lid, kid, kp in obs_list:
        by_kf.setdefault(kid, []).append((lid, kp))
    for kid, obs in by_kf.items():
        kf = smap.keyframes[kid]
        lid_arr = np.array([o[0] for o in obs])
        kp_arr = np.array([o[1] for o in obs])
        uv, z = project(camera, kf.T_wc, np.stack([smap.landmarks[i].position for i in lid_arr]))
        with np.errstate(divide="ignore", invalid="ignore"):
            bad = ~((z > 0) & (np.linalg.norm(uv - kf.uv[kp_arr], axis=1) < outlier_px)
                    & (np.abs(BF / z - BF / kf.z[kp_arr]) < outlier_px))
        for lid in lid_arr[bad]:
            smap.remove_observation(int(lid), kid)
        n_out += int(bad.sum())
    stats = BAStats(len(kfs), len(lms), graph.size(), int(opt.iterations()), float(e0), float(e1), n_out)
    logger.debug("BA: %s", stats)
    return stats
