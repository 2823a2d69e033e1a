"""Global consistency with GTSAM: the keyframe pose graph that closes a loop, and a global bundle adjustment.

**Pose graph** (ORB-SLAM2's essential graph, with Pose3 instead of Sim3: RGB-D depth fixes the scale):
one node per keyframe; ``BetweenFactorPose3`` edges along a spanning tree (each keyframe to the earlier
keyframe it shares most landmarks with), between keyframes sharing at least ``min_covisible`` landmarks, and
along every accepted loop. Non-loop edges measure the keyframes' current relative poses, so before a loop is
added the graph is at its optimum; the loop edge pulls the drift out, and the optimiser spreads it along the
graph. All edges share one diagonal noise model (ORB-SLAM2 uses identity information for all). Loop edges
are robust (Huber), so that a wrong loop the rest of the graph (and earlier loops) contradicts cannot drag
it far; the odometry edges are Gaussian, as in ORB-SLAM2: a robust kernel there makes the edge where the
drift is taken up look like an outlier, and the graph then refuses to close true loops (measured on
fr1_xyz: 4 of 5.6 deg left open). The loop's old keyframe is held fixed (ORB-SLAM2's gauge): the old map
stays where it was and the new part moves onto it.

As in :mod:`advslam.slam.ba`, a solve is three steps so that it can run in a worker process:
:func:`build_pose_graph` copies what it needs out of the map as arrays, :func:`solve_pose_graph` optimises them
(GTSAM only; picklable in and out), and the caller (:mod:`advslam.slam.loop`) writes the result back.
Levenberg-Marquardt with a fixed ordering is deterministic: the same problem gives the same bits.

**Global BA** (:func:`global_bundle_adjustment`): the windowed BA of :mod:`advslam.slam.ba` over every keyframe
and every landmark seen twice (the rest ride with their keyframe), for the end of a run.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from advslam.errors import SlamError

logger = logging.getLogger(__name__)

SPANNING, COVISIBILITY, LOOP = 0, 1, 2


def covisibility(smap) -> dict[tuple[int, int], int]:
    """Shared-landmark counts ``{(a, b): n}`` (a < b) of every pair of keyframes that share a landmark."""
    counts: dict[tuple[int, int], int] = {}
    for lm in smap.landmarks.values():
        kids = sorted(int(k) for k in lm.observations)
        for i, a in enumerate(kids):
            for b in kids[i + 1:]:
                counts[(a, b)] = counts.get((a, b), 0) + 1
    return counts


@dataclass
class PoseGraphProblem:
    """A pose graph as plain arrays: what :func:`solve_pose_graph` needs and nothing of the map."""

    kf_ids: np.ndarray  #: (n,) keyframe ids
    poses: np.ndarray  #: (n, 4, 4) initial T_wc
    edge_i: np.ndarray  #: (m,) index into kf_ids
    edge_j: np.ndarray  #: (m,)
    measured: np.ndarray  #: (m, 4, 4) T_i^-1 T_j
    kind: np.ndarray  #: (m,) SPANNING / COVISIBILITY / LOOP
    fixed: int  #: index (into kf_ids) of the keyframe held fixed
    sigma_rot: float = 0.01  #: rad
    sigma_trans: float = 0.01  #: m
    huber_k: float = 1.345  #: on the loop edges only
    #: loop edges' sigmas relative to the others: one loop is measured at once from >= 40 3D inliers, while
    #: an odometry edge stands for drift accumulated along the chain; a loop edge as loose as an odometry
    #: edge would also be taken for an outlier by its Huber kernel once the drift exceeds a few sigmas
    loop_sigma_scale: float = 0.1
    max_iterations: int = 50


@dataclass
class PoseGraphSolution:
    poses: np.ndarray  #: (n, 4, 4) optimised T_wc, in kf_ids order
    iterations: int
    error_before: float
    error_after: float


def build_pose_graph(smap, loops: list[tuple[int, int, np.ndarray]], fixed_kf: int,
                     initial: dict[int, np.ndarray] | None = None, min_covisible: int = 100,
                     covis: dict[tuple[int, int], int] | None = None, **solver) -> PoseGraphProblem:
    """The essential graph of ``smap`` plus ``loops`` (``(kf_a, kf_b, T_a_b)`` measured relative poses).

    Non-loop edges measure the keyframes' current ``T_wc``; ``initial`` overrides the starting values of some
    keyframes (the loop correction propagated to the current keyframe's neighbours, as ORB-SLAM2 does before
    optimising). ``solver`` sets :class:`PoseGraphProblem`'s sigmas, Huber threshold and iterations.
    """
    kfs = sorted(smap.keyframes, key=lambda k: k.id)
    if len(kfs) < 2:
        raise SlamError(f"a pose graph needs at least 2 keyframes, the map has {len(kfs)}")
    ids = np.array([int(k.id) for k in kfs])
    index = {int(k): i for i, k in enumerate(ids)}
    if fixed_kf not in index:
        raise SlamError(f"keyframe {fixed_kf} to hold fixed is not in the map (ids {ids[0]}..{ids[-1]})")
    T = np.stack([k.T_wc for k in kfs]).astype(np.float64)
    covis = covisibility(smap) if covis is None else covis
    edges: dict[tuple[int, int], int] = {}
    # Spanning tree: each keyframe hangs off the earlier keyframe it shares most landmarks with (the latest
    # on ties), or off its predecessor if it shares none, so the graph is always connected.
    best: dict[int, tuple[int, int]] = {}
    for (a, b), n in covis.items():  # a < b: a is the earlier one
        if b in index and a in index and (n, a) > best.get(b, (0, -1)):
            best[b] = (n, a)
    for i in range(1, len(ids)):
        parent = best.get(int(ids[i]), (0, int(ids[i - 1])))[1]
        edges[(index[parent], i)] = SPANNING
    for (a, b), n in sorted(covis.items()):
        if n >= min_covisible and a in index and b in index:
            edges.setdefault((index[a], index[b]), COVISIBILITY)
    ei, ej, meas, kind = [], [], [], []
    for (i, j), k in sorted(edges.items()):
        ei.append(i), ej.append(j), kind.append(k)
        meas.append(np.linalg.inv(T[i]) @ T[j])
    for a, b, T_ab in loops:
        if a not in index or b not in index:
            continue  # a keyframe of an old loop was culled since
        ei.append(index[a]), ej.append(index[b]), kind.append(LOOP)
        meas.append(np.asarray(T_ab, np.float64))
    init = T.copy()
    for kid, Tw in (initial or {}).items():
        if kid in index:
            init[index[kid]] = Tw
    return PoseGraphProblem(kf_ids=ids, poses=init, edge_i=np.array(ei), edge_j=np.array(ej),
                            measured=np.stack(meas), kind=np.array(kind), fixed=index[fixed_kf], **solver)


def orthonormal(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation projected back onto SO(3) (products of many poses drift off it slightly)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def solve_pose_graph(p: PoseGraphProblem) -> PoseGraphSolution:
    """Levenberg-Marquardt over the graph, the ``fixed`` keyframe held by a tight prior."""
    import gtsam
    from gtsam.symbol_shorthand import X

    # GTSAM's Pose3 tangent is (rotation, translation).
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([p.sigma_rot] * 3 + [p.sigma_trans] * 3))
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(p.huber_k),
                                            gtsam.noiseModel.Diagonal.Sigmas(
                                                p.loop_sigma_scale * np.array([p.sigma_rot] * 3 + [p.sigma_trans] * 3)))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i, T in enumerate(p.poses):
        values.insert(X(i), gtsam.Pose3(orthonormal(T)))
    graph.add(gtsam.PriorFactorPose3(X(p.fixed), gtsam.Pose3(orthonormal(p.poses[p.fixed])),
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for i, j, M, kind in zip(p.edge_i, p.edge_j, p.measured, p.kind):
        graph.add(gtsam.BetweenFactorPose3(X(int(i)), X(int(j)), gtsam.Pose3(orthonormal(M)),
                                           robust if kind == LOOP else base))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(p.max_iterations)
    params.setRelativeErrorTol(1e-6)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    e0 = float(graph.error(values))
    result = opt.optimize()
    poses = np.stack([result.atPose3(X(i)).matrix() for i in range(len(p.poses))])
    # The prior holds the fixed pose to ~1e-6; take out that residue so it stays exactly where it was.
    poses = (p.poses[p.fixed] @ np.linalg.inv(poses[p.fixed]))[None] @ poses
    poses[p.fixed] = p.poses[p.fixed]
    return PoseGraphSolution(poses=poses,
                             iterations=int(opt.iterations()), error_before=e0,
                             error_after=float(graph.error(result)))


def global_bundle_adjustment(smap, camera, iterations: int = 20, max_landmarks: int | None = None,
                             min_obs: int = 2):
    """Bundle adjustment over every keyframe and landmark of ``smap`` (the first keyframe held fixed), for
    the end of a run; writes the optimum into the map and returns :class:`advslam.slam.ba.BAStats`, or None
    when there is nothing to adjust.

    The windowed BA's problem builder, solver and write-back, with the window opened to the whole map:
    one owner for the BA's factors and outlier rule. ``max_landmarks=None`` keeps every landmark seen twice.
    """
    from advslam.slam.ba import apply, build_problem, solve

    problem = build_problem(smap, camera, window=len(smap.keyframes), max_iterations=iterations,
                            min_obs=min_obs, max_landmarks=max_landmarks, whole_map=True)
    if problem is None:
        return None
    return apply(smap, camera, problem, solve(problem))
