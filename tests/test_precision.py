"""Where the gradient is computed changes the SLAM's numbers only within the documented tolerance (issue 29).

A GPU computes the surrogate's convolutions in another order (and may use TF32) than the CPU, so its
perturbation differs from the CPU's wherever a gradient is near zero. This stands in for that on the CPU: the
same perturbation computed in float64 and in float32. The tolerance (README, Reproducibility): FGSM's signs
agree on >= 99.9 % of the values, PGD's deltas stay in the eps-ball and (3 steps) differ by more than one grey
level on < 15 % of them, and the SLAM tracks the same frames, its ATE within 1 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("shared")

MNV2 = "tflite:mobilenet_v2_1.0_224_quant"


@pytest.fixture(scope="module")
def sequence(shared):
    from advslam.data.tum import TumSequence

    return TumSequence(shared("data/tum/rgbd_dataset_freiburg1_xyz_head150"), max_frames=12)


@pytest.fixture(scope="module")
def frames(sequence):
    return list(sequence)


def _both(spec: str, resolution: str):
    from advslam.attacks.surrogates import load_surrogate

    return (load_surrogate(spec, resolution=resolution).eval(),
            load_surrogate(spec, resolution=resolution).eval().double())


def _signs(surrogate, frames, dtype):
    from advslam.attacks.base import to_tensor
    from advslam.attacks.registry import make_attack

    attack = make_attack(surrogate, "fgsm", 0.1)
    return np.concatenate([attack.gradient_sign(to_tensor(f.rgb[None], "cpu").to(dtype), None)
                           .permute(0, 2, 3, 1).numpy() for f in frames])


@pytest.mark.parametrize("spec,resolution", [(MNV2, "resize"), ("feature:xfeat:match", "native")])
def test_fgsm_signs_agree_across_precisions(frames, spec, resolution) -> None:
    import torch

    s32, s64 = _both(spec, resolution)
    g32, g64 = _signs(s32, frames[:2], torch.float32), _signs(s64, frames[:2], torch.float64)
    assert (g32 == g64).mean() >= 0.999


def test_pgd_stays_in_the_ball_and_close_across_precisions(frames) -> None:
    import torch

    from advslam.attacks.base import to_tensor
    from advslam.attacks.registry import make_attack

    eps = 0.03
    s32, s64 = _both(MNV2, "resize")
    x = to_tensor(frames[0].rgb[None], "cpu")
    deltas = []
    for sur, dtype in ((s32, torch.float32), (s64, torch.float64)):
        # No random start: a float64 draw is not the float32 one, and the test is of the gradient's arithmetic.
        attack = make_attack(sur, "pgd", eps, steps=3)
        deltas.append(attack.perturbation(x.to(dtype), None, None).double().numpy())
    d32, d64 = deltas
    assert np.abs(d32).max() <= eps + 1e-6 and np.abs(d64).max() <= eps + 1e-9
    # A sign flipped at one step moves a value by 2 alpha and the later steps start from there: the flips
    # compound with the steps (measured: 6.5 % of values at 3 steps), so the SLAM-level test is the one to trust.
    assert (np.abs(d32 - d64) > 1 / 255).mean() < 0.15


def test_the_slam_tracks_the_same_under_either_precisions_perturbation(sequence, frames) -> None:
    import torch
    from evo.core.trajectory import PoseTrajectory3D

    from advslam.attacks.apply import apply_perturbation
    from advslam.eval.metrics import evaluate_trajectories, read_tum
    from advslam.slam.config import SlamConfig
    from advslam.slam.system import track

    results = {}
    for sur, dtype in zip(_both(MNV2, "resize"), (torch.float32, torch.float64)):
        signs = _signs(sur, frames, dtype)
        attacked = [f.replace(rgb=apply_perturbation(f.rgb, (0.1 * g).astype(np.float32)))
                    for f, g in zip(frames, signs)]
        res = track(attacked, sequence.camera, SlamConfig(features="orb", profile="orbslam2"))
        est = PoseTrajectory3D(poses_se3=list(res.poses), timestamps=res.timestamps)
        results[dtype] = (res.tracked, evaluate_trajectories(read_tum(sequence.groundtruth_path), est, res.tracked,
                                                             degenerate_ok=True)["ate_rmse_se3_m"])
    (t32, ate32), (t64, ate64) = results.values()
    assert np.array_equal(t32, t64)
    assert abs(ate32 - ate64) < 1e-3
