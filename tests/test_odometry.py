"""Dense RGB-D odometry (advslam.slam.odometry): reproducible bits and a pyramid it builds itself."""

from __future__ import annotations

import numpy as np
import pytest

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
    (src, tgt), camera = pair, pair[1]
    (rgb_s, z_s, _), (rgb_t, z_t, _) = src[1], src[0]
    odo = RgbdOdometry(camera, threads=1)
    rng = np.random.default_rng(0)
    results = []
    for _ in range(6):
        junk = [rng.random(n).astype(np.float32) for n in (320 * 240, 160 * 120 * 3, 320 * 240 * 3, 80 * 60 * 3)]
        del junk
        results.append(odo.refine(odo.prepare(rgb_s, z_s), odo.prepare(rgb_t, z_t), np.eye(4)).T_target_source)
    for T in results[1:]:
        np.testing.assert_array_equal(T, results[0])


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
