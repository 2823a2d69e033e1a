"""Local bundle adjustment around the newest keyframe, ORB-SLAM2 style, with GTSAM.

The window is the newest keyframe and its covisible keyframes (those sharing most landmarks with it); their
poses and the landmarks they see are optimised, and the other keyframes that observe those landmarks take
part with their poses held (ORB-SLAM2's "fixed keyframes" of LocalBundleAdjustment), which anchors the
window to the map around it instead of to whichever keyframe happened to be oldest.

Each observation is one ``GenericStereoFactor3D``: the keypoint plus a virtual right-camera coordinate
``u_R = u_L - bf / z`` from its depth, which is how ORB-SLAM2 puts RGB-D depth into a reprojection error
(one residual for the pixel, one that is in effect inverse depth), with its keypoint's sigma (the pyramid
level's scale factor, ORB-SLAM2's invSigma2 weighting; 1 px for single-scale front ends). The loss is
Huber. The oldest keyframe of the window is held (all but) fixed for gauge when no other keyframe observes
its landmarks.

A run is three steps so that the optimisation can leave the tracking thread: :func:`build_problem` copies the
window out of the map as plain arrays, :func:`solve` optimises them (GTSAM only, no map; picklable in and out)
and :func:`apply` writes the optimum back and drops the observations it cannot explain. :class:`BackgroundBA`
runs :func:`solve` in a worker process, the way ORB-SLAM2 runs local mapping beside tracking. A thread would
not do: GTSAM's Python binding holds the GIL while it optimises.

ORB-SLAM2: ``Optimizer::LocalBundleAdjustment``. Departs: GTSAM instead of g2o, and a worker process whose result
lands at a fixed frame instead of the local-mapping thread that a new keyframe interrupts.
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import struct
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from advslam.errors import SlamError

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


@dataclass
class BAProblem:
    """One window as plain arrays: what :func:`solve` needs and nothing of the map."""

    kf_ids: np.ndarray  #: (n,) keyframe ids, the ``n_fixed`` held ones first
    poses: np.ndarray  #: (n, 4, 4) T_wc
    lm_ids: np.ndarray  #: (m,) landmark ids
    points: np.ndarray  #: (m, 3) world positions
    obs_lm: np.ndarray  #: (k,) index into lm_ids
    obs_kf: np.ndarray  #: (k,) index into kf_ids
    obs_kp: np.ndarray  #: (k,) keypoint index in its keyframe
    obs_uvz: np.ndarray  #: (k, 3) undistorted u, v and depth
    intrinsics: tuple[float, float, float, float]  #: fx, fy, cx, cy
    sigma_px: float = 1.0
    #: (k,) each observation's pixel sigma (its keypoint's pyramid level, ORB-SLAM2's invSigma2 weighting);
    #: None: ``sigma_px`` for all (single-scale front ends)
    obs_sigma: np.ndarray | None = None
    huber_k: float = 1.345
    max_iterations: int = 10
    n_fixed: int = 1  #: the first ``n_fixed`` poses are held (priors of 1e-6)

    @property
    def sigmas(self) -> np.ndarray:
        """(k,) every observation's pixel sigma: the factors' noise and the outlier test's unit."""
        return np.full(len(self.obs_lm), self.sigma_px) if self.obs_sigma is None else self.obs_sigma


@dataclass
class BASolution:
    poses: np.ndarray
    points: np.ndarray
    iterations: int
    error_before: float
    error_after: float
    n_factors: int


def build_problem(smap, camera, window: int = 10, sigma_px: float = 1.0, huber_k: float = 1.345,
                  max_iterations: int = 10, min_obs: int = 2, max_landmarks: int | None = None,
                  whole_map: bool = False, min_covisible: int = 1) -> BAProblem | None:
    """The newest keyframe of ``smap``, its ``window - 1`` most covisible keyframes and their landmarks, plus
    up to ``window`` held keyframes that also observe them; None when too few to adjust. ``whole_map``:
    every keyframe (a global BA: only the first is held).

    A window keyframe shares at least ``min_covisible`` landmarks with the newest (:meth:`Map.neighbours`;
    ORB-SLAM2's covisibility edge is 15), or is the one sharing most when none does. A keyframe sharing a
    handful rests its free pose on those few points: with keyframe culling over every covisible keyframe
    (not only 15-point neighbours, as now) one turned 45 deg in a BA on fr1_rpy.

    Every landmark seen twice takes part, as in ORB-SLAM2, or at most ``max_landmarks`` (a cap bounds the
    solve), each window keyframe's best-observed share first, then those seen by most window keyframes. Too
    low a cap starves the newest keyframe: at 500 a window of 10 gave it 50 factors against tracking's ~200
    inliers, and BA moved it by centimetres. The landmarks left out ride with their keyframe in :func:`apply`.
    """
    newest = smap.keyframes[-1]
    if whole_map:
        local = list(smap.keyframes)
    else:
        covis = smap.neighbours(newest, min_covisible)
        local = [newest] + [smap.keyframe(k) for k in sorted(covis, key=lambda k: (-covis[k], -k))[: window - 1]]
    if len(local) < 2:
        return None
    kfs = sorted(local, key=lambda kf: kf.id)
    # A keyframe sees a landmark at most once, so counting ids over the window's keypoints counts observers.
    seen = [kf.landmark_ids[kf.landmark_ids >= 0] for kf in kfs]
    lids, n_obs = np.unique(np.concatenate(seen), return_counts=True)
    # Only landmarks seen twice in the window constrain poses; the rest would just fit themselves.
    lids, n_obs = lids[n_obs >= min_obs], n_obs[n_obs >= min_obs]
    if max_landmarks is None or max_landmarks >= len(lids):
        chosen = lids.astype(np.int64)  # every one (np.unique sorts): no cap to share out
    else:
        # Every keyframe keeps a fair share of its landmarks: ranked by observers alone, the chosen would all
        # be the old, much-seen ones, leaving the newest keyframe (whose landmarks only it and its predecessor
        # see yet) with a handful of factors, and BA free to move it by centimetres.
        ranked = lids[np.lexsort((lids, -n_obs))]
        rank_of = {lid: k for k, lid in enumerate(ranked.tolist())}
        quota = max_landmarks // len(kfs)
        share = [ranked[np.sort(np.array([rank_of[lid] for lid in ids.tolist() if lid in rank_of], np.int64))[:quota]]
                 for ids in seen]
        picked = np.unique(np.concatenate(share))
        rest = ranked[~np.isin(ranked, picked)][: max(max_landmarks - len(picked), 0)]
        chosen = np.sort(np.concatenate([picked, rest]).astype(np.int64))
    if not len(chosen):
        return None
    # Keyframes outside the window that observe the chosen landmarks: held, at most ``window`` of them, those
    # observing most first. Without any, the oldest window keyframe is held instead.
    in_window = {kf.id for kf in kfs}
    counts: dict[int, int] = {}
    for lid in chosen.tolist():
        for kid in smap.landmarks[lid].observations:
            if kid not in in_window:
                counts[kid] = counts.get(kid, 0) + 1
    fixed = sorted(sorted(counts, key=lambda k: (-counts[k], -k))[:window])
    if kfs[0].id == 0 or not fixed:  # the first keyframe defines the world and never moves (as in ORB-SLAM2)
        fixed, kfs = sorted(fixed + [kfs[0].id]), kfs[1:]
    kfs = [smap.keyframe(k) for k in fixed] + kfs
    n_fixed = len(fixed)
    obs_lm, obs_kf, obs_kp = [], [], []
    for i, kf in enumerate(kfs):
        kp = np.flatnonzero(kf.landmark_ids >= 0)
        kp = kp[np.isin(kf.landmark_ids[kp], chosen) & (kf.z[kp] > 0)]  # no depth: no right coordinate
        obs_lm.append(np.searchsorted(chosen, kf.landmark_ids[kp]))
        obs_kf.append(np.full(len(kp), i))
        obs_kp.append(kp)
    obs_kf_arr, obs_kp_arr = np.concatenate(obs_kf), np.concatenate(obs_kp)
    uvz = np.concatenate([np.column_stack([kf.uv[kp], kf.z[kp]]) for kf, kp in zip(kfs, obs_kp)])
    multi_scale = any(kf.features.sigma is not None for kf in kfs)
    obs_sigma = np.concatenate([np.broadcast_to(kf.features.sigmas(kp), (len(kp),)) for kf, kp in zip(kfs, obs_kp)]
                               ).astype(float) * sigma_px if multi_scale else None
    return BAProblem(
        kf_ids=np.array([kf.id for kf in kfs]), poses=np.stack([kf.T_wc for kf in kfs]).astype(float),
        lm_ids=chosen, points=np.array([smap.landmarks[int(i)].position for i in chosen]).astype(float),
        obs_lm=np.concatenate(obs_lm), obs_kf=obs_kf_arr, obs_kp=obs_kp_arr,
        obs_uvz=uvz.astype(float), intrinsics=(camera.fx, camera.fy, camera.cx, camera.cy),
        sigma_px=sigma_px, obs_sigma=obs_sigma, huber_k=huber_k, max_iterations=max_iterations, n_fixed=n_fixed)


def solve(p: BAProblem) -> BASolution:
    """Levenberg-Marquardt over the window; the first pose is held fixed."""
    import gtsam
    from gtsam.symbol_shorthand import L, X

    fx, fy, cx, cy = p.intrinsics
    K = gtsam.Cal3_S2Stereo(fx, fy, 0.0, cx, cy, BF / fx)
    noises: dict[float, object] = {}  # one robust noise model per sigma (an ORB pyramid has 8)

    def noise(sigma: float):
        if sigma not in noises:
            noises[sigma] = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(p.huber_k),
                                                           gtsam.noiseModel.Isotropic.Sigma(3, sigma))
        return noises[sigma]

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i, T in enumerate(p.poses):
        values.insert(X(i), gtsam.Pose3(T))
    # Gauge: a very tight prior, not NonlinearEquality, whose hard constraint made each LM step ~5x dearer.
    for i in range(p.n_fixed):
        graph.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(p.poses[i]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for j, P in enumerate(p.points):
        values.insert(L(j), P)
    for j, i, (u, v, z), sigma in zip(p.obs_lm, p.obs_kf, p.obs_uvz, p.sigmas):
        graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u, u - BF / z, v), noise(float(sigma)), X(int(i)),
                                              L(int(j)), K))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(p.max_iterations)
    params.setRelativeErrorTol(1e-4)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    e0 = graph.error(values)
    result = opt.optimize()
    return BASolution(poses=np.stack([result.atPose3(X(i)).matrix() for i in range(len(p.poses))]),
                      points=np.stack([np.asarray(result.atPoint3(L(j)), float) for j in range(len(p.points))]),
                      iterations=int(opt.iterations()), error_before=float(e0), error_after=float(graph.error(result)),
                      n_factors=int(graph.size()))


def apply(smap, camera, p: BAProblem, s: BASolution, outlier_px: float = 4.0) -> BAStats:
    """Write the optimum into ``smap`` (the map must not have changed since :func:`build_problem`), move the
    landmarks the problem left out with their reference keyframe (:meth:`Map.move_keyframes`), and drop
    the observations it still cannot explain (more than ``outlier_px`` sigmas off, pixels at sigma 1):
    mismatches that survived RANSAC."""
    from advslam.slam.geometry import project

    # The landmarks left out of the problem (seen once in the window, or past max_landmarks) ride with their
    # reference keyframe: left where they were, a keyframe's fresh depth points would sit centimetres off its
    # corrected pose, and the next frame, tracking both, would be pulled between the two (measured: xfeat on
    # the fr1_rpy head, ATE 0.029-0.030 -> 0.027-0.028 m over three seeds, false-tracked 1.5-2 % -> 0 %).
    free = dict(zip(p.kf_ids[p.n_fixed:].tolist(), s.poses[p.n_fixed:]))
    smap.move_keyframes(free, skip=set(p.lm_ids.tolist()))
    for lid, P in zip(p.lm_ids, s.points):
        smap.landmarks[int(lid)].position = P
    n_out = 0
    sigmas = p.sigmas
    for i, kid in enumerate(p.kf_ids):
        sel = p.obs_kf == i
        if not sel.any():
            continue
        uv, z = project(camera, s.poses[i], s.points[p.obs_lm[sel]])
        meas = p.obs_uvz[sel]
        gate = outlier_px * sigmas[sel]  # in sigmas, as the factors
        with np.errstate(divide="ignore", invalid="ignore"):
            bad = ~((z > 0) & (np.linalg.norm(uv - meas[:, :2], axis=1) < gate)
                    & (np.abs(BF / z - BF / meas[:, 2]) < gate))
        for lid in p.lm_ids[p.obs_lm[sel][bad]]:
            smap.remove_observation(int(lid), int(kid))
        n_out += int(bad.sum())
    smap.version += 1
    stats = BAStats(len(p.kf_ids), len(p.lm_ids), s.n_factors, s.iterations, s.error_before, s.error_after, n_out)
    logger.debug("BA: %s", stats)
    return stats


class _Worker:
    """A ``python -m advslam.slam.ba`` child that runs pickled ``(job, function, problem)`` triples read from its
    stdin (the windowed BA's :func:`solve`, the loop closer's pose graph) and writes back ``(job, result)``.

    A plain subprocess rather than multiprocessing: spawn and forkserver re-import the parent's main module,
    which breaks every user script without an ``if __name__ == "__main__"`` guard, and fork would copy the
    parent's torch/OpenMP thread pools half-alive. Jobs are numbered so that a result nobody collected (a run
    stopped between a submit and its collect) is never taken for the next run's.
    """

    def __init__(self, role: str) -> None:
        self.role = role
        self.proc = subprocess.Popen([sys.executable, "-m", "advslam.slam.ba"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE)
        self._jobs = 0

    def _died(self) -> str:
        return (f"the {self.role} worker (pid {self.proc.pid}) exited with code {self.proc.wait()}; run with "
                f"SlamConfig({self.role}_background=False) to see the error inline")

    def send(self, fn, problem) -> int:
        """Start ``fn(problem)``; returns the job number to :meth:`receive` its result with."""
        self._jobs += 1
        try:
            _write(self.proc.stdin, (self._jobs, fn, problem))
        except (BrokenPipeError, OSError) as e:
            raise SlamError(self._died()) from e
        except BaseException:  # e.g. Ctrl-C mid-write: the pipe holds half a job, so this worker is done
            self.proc.kill()
            raise
        return self._jobs

    def receive(self, job: int):
        """The result of ``job`` (raised if it is an exception); results of earlier jobs are read past."""
        while True:
            try:
                out = _read(self.proc.stdout)
            except (OSError, EOFError, pickle.UnpicklingError) as e:
                raise SlamError(self._died()) from e
            except BaseException:  # e.g. Ctrl-C mid-read: the rest of the message would be read as the next
                self.proc.kill()
                raise
            if out is None:
                raise SlamError(self._died())
            done, result = out
            if done == job:
                break
            logger.debug("%s worker: dropped the uncollected result of job %d", self.role, done)
        if isinstance(result, BaseException):
            raise result
        return result

    def alive(self) -> bool:
        return self.proc.poll() is None


def _write(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _read(stream):
    head = stream.read(8)
    if len(head) < 8:
        return None
    return pickle.loads(stream.read(struct.unpack("<Q", head)[0]))


_WORKERS: dict[str, _Worker] = {}


def worker(role: str = "ba") -> _Worker:
    """One worker per role for the whole Python session (starting one costs about a second); a dead one is
    replaced. Roles do not share one, so one role's wait never queues behind the other's job (ORB-SLAM2's
    LocalMapping and LoopClosing are separate threads). Collect from the worker that was sent to (a
    :class:`Ticket`): a replacement never ran the job."""
    w = _WORKERS.get(role)
    if w is None or not w.alive():
        w = _WORKERS[role] = _Worker(role)
    return w


@dataclass(frozen=True)
class Ticket:
    """A job in flight: the worker it was sent to and its number there."""

    worker: _Worker
    job: int

    @classmethod
    def submit(cls, role: str, fn, problem) -> "Ticket":
        w = worker(role)
        return cls(w, w.send(fn, problem))

    def result(self):
        return self.worker.receive(self.job)


class BackgroundBA:
    """One bundle adjustment in flight at a time, in a worker process.

    :meth:`submit` starts one on a window copied out of the map; :meth:`collect` waits for it and applies it.
    The tracker collects at fixed points of the sequence (before the next keyframe changes the map, and at the
    end), never "whenever it is done", so a run is the same however fast the worker is.
    """

    def __init__(self, smap, camera) -> None:
        self.map, self.camera = smap, camera
        self._pending: tuple[BAProblem, Ticket] | None = None

    @property
    def pending(self) -> bool:
        return self._pending is not None

    def submit(self, problem: BAProblem) -> None:
        if self._pending is not None:
            raise SlamError("collect() the running bundle adjustment before submitting another")
        self._pending = problem, Ticket.submit("ba", solve, problem)

    def collect(self) -> BAStats | None:
        if self._pending is None:
            return None
        (problem, ticket), self._pending = self._pending, None
        return apply(self.map, self.camera, problem, ticket.result())


def _serve() -> None:
    """The worker's loop: (job, function, problem) in, (job, result or the exception) out, until stdin closes."""
    # Ctrl-C (or a Jupyter kernel's interrupt/shutdown) reaches the whole process group; the tracker handles
    # it, and this worker ends when the tracker's end of the pipe closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    # Below the tracker in priority: a result is needed only at the next keyframe, a frame's is needed now.
    os.nice(5)
    # One core: GTSAM's TBB pool would otherwise spread over all of them and stall the tracker's OpenMP teams.
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    sys.stdout = sys.stderr  # nothing but results may reach the pipe
    while (msg := _read(stdin)) is not None:
        job, fn, problem = msg
        try:
            out = fn(problem)
        except Exception as e:  # handed back to the tracker, which raises it
            out = e
        _write(stdout, (job, out))


if __name__ == "__main__":
    # Serve from the imported module, not ``__main__``, so that results unpickle as advslam.slam.ba classes.
    from advslam.slam.ba import _serve as serve

    serve()
