"""Dense RGB-D odometry (advslam.slam.odometry): reproducible bits and a pyramid it builds itself."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from advslam.data.camera import Camera
from advslam.errors import SlamError
from advslam.slam.geometry import pose_delta
from advslam.slam.odometry import RgbdOdometry


@pytest.fixture(scope="module")
def pair():
    from advslam.data.synth.render import SYNTH_CAMERA, Renderer

    renderer = Renderer(seed=0)
    frames = []
    for dx in (0.0, 0.02):
        T = np.eye(4)
        T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # looking along +x of the room, TUM camera axes
        T[:3, 3] = [0.5 + dx, 0.0, 1.2]
        rgb, z, _ = renderer.render(T)
        frames.append((rgb, np.where(np.isfinite(z), z, 0.0).astype(np.float32), T))
    return frames, SYNTH_CAMERA


def test_the_result_does_not_depend_on_what_the_heap_held(pair):
    """Open3D 0.20's Image.pyrdown leaves border pixels of a float image to whatever its buffer held, so a
    refinement on its own pyramid moved by up to 4e-5 m with the garbage freed before it; ours must not."""
    frames, camera = pair
    (rgb_t, z_t, _), (rgb_s, z_s, _) = frames
    odo = RgbdOdometry(camera, threads=1)
    rng = np.random.default_rng(0)
    results = []
    for _ in range(6):
        junk = [rng.random(n).astype(np.float32) for n in (320 * 240, 160 * 120 * 3, 320 * 240 * 3, 80 * 60 * 3)]
        del junk
        results.append(odo.refine(odo.prepare(rgb_s, z_s), odo.prepare(rgb_t, z_t), np.eye(4)).T_target_source)
    for T in results[1:]:
        np.testing.assert_array_equal(T, results[0])


def _open3d_own_refinement(odo, source, target, init):
    """The same refinement through Open3D's own multi-scale call, one level at a time (the loop odometry.py
    replaced with its own over Open3D's one-step kernel, to prepare each image once)."""
    import open3d as o3d
    import open3d.core as o3c

    from advslam.slam.geometry import DEPTH_MAX

    OD, RGBD = o3d.t.pipelines.odometry, o3d.t.geometry.RGBDImage
    T = o3c.Tensor(init)
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)  # as odo.threads=1: Open3D's parallel sums are not reproducible
    try:
        for lvl in reversed(range(len(odo.levels))):
            s, t = source[lvl], target[lvl]
            r = OD.rgbd_odometry_multi_scale(RGBD(s.color, s.depth), RGBD(t.color, t.depth),
                                             odo.levels[lvl]["K_t"], T, 1.0, DEPTH_MAX,
                                             [odo.levels[lvl]["criteria"]], OD.Method.Hybrid, odo._params)
            T = r.transformation
    finally:
        o3d.utility.set_max_threads(before)
    return T.numpy(), r.fitness, r.inlier_rmse


@pytest.mark.parametrize("tolerance", [None, 0.2])
def test_the_refinement_gives_open3d_own_bits(pair, tolerance):
    """Bit for bit what Open3D's multi-scale call gives, with its default convergence test (every iteration
    runs) and with a loose one (the early exit taken), from a start 1 cm and 1 deg off; and again against the
    same target, whose gradients are then the cached ones."""
    import open3d as o3d

    frames, camera = pair
    (rgb_t, z_t, T_t), (rgb_s, z_s, T_s) = frames
    odo = RgbdOdometry(camera, threads=1)
    if tolerance is not None:
        for level in odo.levels:
            n = level["criteria"].max_iteration
            level["criteria"] = o3d.t.pipelines.odometry.OdometryConvergenceCriteria(n, tolerance, tolerance)
    init = np.linalg.inv(T_t) @ T_s
    init[:3, 3] += 0.01
    c, s_ = np.cos(np.radians(1.0)), np.sin(np.radians(1.0))
    init[:3, :3] = init[:3, :3] @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    source, target = odo.prepare(rgb_s, z_s), odo.prepare(rgb_t, z_t)
    want_T, want_fitness, want_rmse = _open3d_own_refinement(odo, source, target, init)
    kernel, steps = odo.OD.compute_odometry_result_hybrid, []
    odo.OD = SimpleNamespace(compute_odometry_result_hybrid=lambda *a: steps.append(1) or kernel(*a))
    for _ in range(2):
        steps.clear()
        r = odo.refine(source, target, init)
        np.testing.assert_array_equal(r.T_target_source, want_T)
        assert (r.fitness, r.inlier_rmse) == (want_fitness, want_rmse)
        # the default test runs every iteration; the loose one exits early
        assert len(steps) == odo.work if tolerance is None else 0 < len(steps) < odo.work
    assert r.ok


def test_the_pyramid_halves_each_level_and_recovers_a_known_motion(pair):
    frames, camera = pair
    (rgb_t, z_t, T_t), (rgb_s, z_s, T_s) = frames
    odo = RgbdOdometry(camera, scale=0.5, iterations=(6, 4, 3), threads=1)
    levels = odo.prepare(rgb_s, z_s)
    assert [im.color.as_tensor().shape[:2] for im in levels] == [(240, 320), (120, 160), (60, 80)]
    assert odo.work == 13
    r = odo.refine(levels, odo.prepare(rgb_t, z_t), np.eye(4))
    truth = np.linalg.inv(T_t) @ T_s  # source camera into the target camera
    dt, dr = pose_delta(truth, r.T_target_source)
    assert r.ok and dt < 0.003 and dr < 0.2, (dt, dr)  # 2 cm of motion from an identity start


@pytest.mark.parametrize("axis", [0, 1])
def test_every_level_puts_intensity_and_depth_on_one_grid(axis):
    """Intensity and depth the same ramp along x (or y): at every level the pyramid's intensity and the depth
    sampled through that level's intrinsics must agree, with no offset between them (pixel-centre intrinsics
    on cv2.pyrDown's grid, which keeps the even pixels, put them a quarter pixel apart at level 1)."""
    W, H = 640, 480
    cam = Camera("ramp", fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=W, height=H)
    coord = np.mgrid[0:H, 0:W][1 - axis].astype(np.float64)  # the full-resolution pixel's x (or y)
    ramp = np.round(coord / coord.max() * 255) / 255
    rgb = np.repeat((ramp * 255).astype(np.uint8)[..., None], 3, axis=2)
    depth = (1.0 + ramp).astype(np.float32)  # depth 1..2 m, on the intensity's ramp
    odo = RgbdOdometry(cam, scale=0.5, iterations=(1, 1, 1), threads=1)
    for level, im in zip(odo.levels, odo.prepare(rgb, depth)):
        g = im.color.as_tensor().numpy()[8:-8, 8:-8, 0].astype(np.float64)  # away from the blur's border
        d = im.depth.as_tensor().numpy()[8:-8, 8:-8, 0].astype(np.float64) - 1.0
        step = 1.0 / (level["size"][axis] - 1)  # the ramp's rise over one pixel of this level
        assert abs(np.mean(g - d)) < 0.1 * step, (level["size"], np.mean(g - d) / step)


def test_bad_settings_are_refused():
    cam = Camera("test", fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    for kw in ({"iterations": ()}, {"iterations": (6, 0)}, {"scale": 0.0}, {"scale": 1.5}):
        with pytest.raises(SlamError, match="dense odometry"):
            RgbdOdometry(cam, **kw)
