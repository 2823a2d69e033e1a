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


def bundle_adjust(smap: Map, camera: Camera, window: int = 6, sigma_px: float = 1.0, huber_k: float = 1.345,
                  max_iterations: int = 10, outlier_px: float = 4.0, min_depth_obs: int = 2) -> BAStats | None:
    """Refine the last ``window`` keyframes' poses and their landmarks in place; None when too few."""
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
    lms = [smap.landmarks[i] for i in sorted(lids)
           if sum(k in in_window for k in smap.landmarks[i].observations) >= min_depth_obs]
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

    # Drop observations the optimum still cannot explain (mismatches that survived RANSAC).
    n_out = 0
    for lid, kid, kp in obs_list:
        lm = smap.landmarks.get(lid)
        if lm is None:
            continue
        kf = smap.keyframes[kid]
        uv, z = project(camera, kf.T_wc, lm.position[None])
        if not (z[0] > 0 and np.linalg.norm(uv[0] - kf.uv[kp]) < outlier_px
                and abs(BF / z[0] - BF / kf.z[kp]) < outlier_px):
            smap.remove_observation(lid, kid)
            n_out += 1
    stats = BAStats(len(kfs), len(lms), graph.size(), int(opt.iterations()), float(e0), float(e1), n_out)
    logger.debug("BA: %s", stats)
    return stats
