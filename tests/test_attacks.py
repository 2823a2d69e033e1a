"""Attacks (FGSM, PGD, MI-/DI-FGSM), the noise control, applying perturbations, depth helpers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torchattacks

from advslam.attacks.apply import apply_perturbation, channel_sign_agreement, grey_delta, perturbation_stats
from advslam.attacks.registry import make_attack
from advslam.attacks.seeds import target_label
from advslam.attacks.base import STUDY_EPS, to_tensor
from advslam.attacks.depth import (DEPTH_FACTOR, DEPTH_RANGE_M, KINECT_SIGMA_COEF, apply_depth_perturbation,
                                   attack_depth, depth_delta_m, depth_to_image, depth_to_rgb_uint8, kinect_sigma)
from advslam.attacks.fgsm import FGSM
from advslam.attacks.noise import SignNoise, sign_noise
from advslam.attacks.pgd import DIFGSM, MIFGSM, PGD, TIFGSM, gaussian_kernel
from advslam.attacks.surrogates import load_surrogate
from advslam.errors import AttackError

MOBILENET_V2 = "models/imagenet/mobilenet_v2_1.0_224_quant.tflite"


@pytest.fixture(scope="module")
def images():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(2, 48, 64, 3), dtype=np.uint8)


# ---- agreement with torchattacks --------------------------------------------------------------------


def test_fgsm_equals_torchattacks(model, images):
    x = to_tensor(images)
    labels = model(x).argmax(1)  # our untargeted label: the clean top-1
    ours = FGSM(model, eps=8 / 255)(x)
    ref = torchattacks.FGSM(model, eps=8 / 255)(x, labels)
    assert torch.allclose(ours, ref, atol=1e-6, rtol=0)
    assert (ours != x).float().mean() > 0.9  # it did perturb


def test_fgsm_single_pass_equals_prepare_then_loss(model, images):
    x = to_tensor(images)
    atk = FGSM(model, 0.1)
    generic = atk.gradient(x, model.prepare(x)).sign().to(torch.int8)
    assert torch.equal(atk.gradient_sign(x), generic)
    assert atk.n_gradients == 2 * len(x)


@pytest.mark.parametrize("targeted", [False, True])
def test_pgd_equals_torchattacks(model, images, targeted):
    x = to_tensor(images)
    ours_atk = PGD(model, eps=8 / 255, alpha=2 / 255, steps=3)
    ref_atk = torchattacks.PGD(model, eps=8 / 255, alpha=2 / 255, steps=3, random_start=False)
    if targeted:
        target = torch.tensor([target_label(model.num_classes, 0, i) for i in range(len(x))])
        ref_atk.set_mode_targeted_by_label(quiet=True)
        ours, ref = ours_atk(x, target), ref_atk(x, target)
    else:
        ours, ref = ours_atk(x), ref_atk(x, model(x).argmax(1))
    assert torch.allclose(ours, ref, atol=1e-6, rtol=0)
    assert ours_atk.n_gradients == 3 * len(x)


def test_mifgsm_equals_torchattacks(model, images):
    x = to_tensor(images)
    ours = MIFGSM(model, eps=8 / 255, steps=3, decay=1.0)(x)
    ref = torchattacks.MIFGSM(model, eps=8 / 255, alpha=(8 / 255) / 3, steps=3, decay=1.0)(x, model(x).argmax(1))
    assert torch.allclose(ours, ref, atol=1e-6, rtol=0)


def test_tifgsm_equals_torchattacks(model, images):
    x = to_tensor(images)
    # diversity_prob=0: torchattacks' input diversity grows the image, ours keeps its size; TI's kernel and the
    # momentum are then compared exactly.
    ours = TIFGSM(model, eps=8 / 255, alpha=2 / 255, steps=3, decay=1.0, diversity_prob=0.0)(x)
    ref = torchattacks.TIFGSM(model, eps=8 / 255, alpha=2 / 255, steps=3, decay=1.0, diversity_prob=0.0)(
        x, model(x).argmax(1))
    assert torch.allclose(ours, ref, atol=1e-6, rtol=0)
    assert not torch.allclose(ours, MIFGSM(model, eps=8 / 255, alpha=2 / 255, steps=3, decay=1.0)(x))


def test_pgd_random_start_equals_torchattacks(model, images):
    x = to_tensor(images)
    torch.manual_seed(5)
    ref = torchattacks.PGD(model, eps=8 / 255, alpha=2 / 255, steps=3, random_start=True)(x, model(x).argmax(1))
    ours = PGD(model, eps=8 / 255, alpha=2 / 255, steps=3, random_start=True)(
        x, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(ours, ref, atol=1e-6, rtol=0)


def test_gaussian_kernel_is_normalised_and_symmetric():
    k = gaussian_kernel(15, 3.0)
    assert k.shape == (15, 15) and float(k.sum()) == pytest.approx(1.0, abs=1e-6)
    assert torch.equal(k, k.T) and int(k.argmax()) == 7 * 15 + 7


# ---- attack properties -------------------------------------------------------------------------------


@pytest.mark.parametrize("cls,kw", [(PGD, {"random_start": True}), (MIFGSM, {}), (DIFGSM, {"decay": 1.0}),
                                    (TIFGSM, {})])
def test_iterative_attacks_stay_in_ball_and_are_seeded(model, images, cls, kw):
    x = to_tensor(images)
    atk = cls(model, eps=0.03, steps=3, **kw)
    a1 = atk(x, generator=torch.Generator().manual_seed(1))
    a2 = atk(x, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a1, a2)
    assert (a1 - x).abs().max() <= 0.03 + 1e-6 and a1.min() >= 0 and a1.max() <= 1
    # Per-image generators: an image's result does not depend on its batch.
    gens = [torch.Generator().manual_seed(7), torch.Generator().manual_seed(8)]
    batch = atk(x, generator=gens)
    alone = atk(x[1:], generator=[torch.Generator().manual_seed(8)])
    # (batched convolutions may round differently, flipping the sign of a near-zero gradient now and then)
    assert ((batch[1:] - alone).abs() > 1e-6).float().mean() < 1e-3


def test_pgd_random_start_depends_on_seed(model, images):
    x = to_tensor(images)
    atk = PGD(model, eps=0.03, steps=1, random_start=True)
    a = atk(x, generator=torch.Generator().manual_seed(1))
    b = atk(x, generator=torch.Generator().manual_seed(2))
    assert not torch.equal(a, b)


def test_pgd_default_alpha_and_params(model):
    atk = make_attack(model, "pgd", 0.1, steps=4)
    assert atk.params() == {"eps": 0.1, "alpha": pytest.approx(0.1 / 4), "steps": 4, "random_start": False}


# ---- noise and grey statistics ---------------------------------------------------------------------


def test_sign_noise_seeded_blocks_and_channels():
    a = sign_noise(50, 70, 0.05, seed=3)
    assert a.shape == (50, 70, 3) and a.dtype == np.float32
    assert set(np.unique(a)) == {np.float32(-0.05), np.float32(0.05)}
    assert np.array_equal(a, sign_noise(50, 70, 0.05, seed=3))
    assert not np.array_equal(a, sign_noise(50, 70, 0.05, seed=4))
    b = sign_noise(50, 70, 0.05, seed=3, block=8, channels="shared")
    assert np.array_equal(b[..., 0], b[..., 2])
    assert np.all(b[:8, :8] == b[0, 0]) and np.all(b[48:, 64:] == b[48, 64])  # partial edge blocks too
    assert np.array_equal(SignNoise(0.05, block=8, channels="shared")(np.zeros((50, 70, 3), np.uint8), 3), b)


def test_grey_change_of_random_signs_and_agreement():
    d = sign_noise(400, 400, 0.1, seed=0)
    s = perturbation_stats(d, 0.1)
    # i.i.d. signs: all three agree with p = 1/4; E|luma . signs| = (1 + 0.772 + 0.402 + 0.174) / 4 = 0.587.
    assert s["channel_sign_agreement"] == pytest.approx(0.25, abs=0.01)
    assert s["grey_rel_eps"] == pytest.approx(0.587, abs=0.01)
    shared = perturbation_stats(sign_noise(100, 100, 0.1, seed=0, channels="shared"), 0.1)
    assert shared["channel_sign_agreement"] == 1.0 and shared["grey_rel_eps"] == pytest.approx(1.0)
    d0 = np.zeros((2, 2, 3), np.float32)
    d0[0, 0] = [1, 1, 1]
    d0[0, 1] = [1, -1, 1]
    assert channel_sign_agreement(d0) == 0.25  # zeros (no change) do not count as agreeing
    assert grey_delta(d0)[0, 1] == pytest.approx(0.299 - 0.587 + 0.114)


def test_grey_stats_after_rounding(images):
    d = sign_noise(48, 64, 8 / 255, seed=1, channels="shared")
    s = perturbation_stats(d, 8 / 255, clean=images[0])
    # Clipping at 0 / 255 can only shrink the delivered change.
    assert 0 < s["mean_abs_grey_uint8"] <= s["mean_abs_grey"] + 1 / 255


# ---- applying a perturbation ------------------------------------------------------------------------


@pytest.mark.parametrize("eps", STUDY_EPS)
def test_apply_bound_and_mask(images, eps):
    rgb = images[0]
    delta = np.random.default_rng(1).uniform(-eps, eps, rgb.shape).astype(np.float32)
    adv = apply_perturbation(rgb, delta)
    assert adv.dtype == np.uint8 and adv.shape == rgb.shape
    assert np.abs(adv / 255.0 - rgb / 255.0).max() <= eps + 0.5 / 255 + 1e-9
    mask = np.zeros(rgb.shape[:2], bool)
    mask[10:30, 5:40] = True
    madv = apply_perturbation(rgb, delta, mask)
    assert np.array_equal(madv[~mask], rgb[~mask])
    assert np.array_equal(madv[mask], adv[mask])


def test_apply_rejects_bad_input(images):
    with pytest.raises(AttackError, match="shape"):
        apply_perturbation(images[0], np.zeros((4, 4, 3), np.float32))
    with pytest.raises(AttackError, match="uint8"):
        apply_perturbation(images[0].astype(np.float32), np.zeros(images[0].shape, np.float32))
    with pytest.raises(AttackError, match="mask"):
        apply_perturbation(images[0], np.zeros(images[0].shape, np.float32), np.ones((48, 64), np.uint8))


# ---- depth ----------------------------------------------------------------------------------------


@pytest.fixture()
def depth():
    rng = np.random.default_rng(2)
    d = (rng.integers(2000, 20000, size=(48, 64)) / DEPTH_FACTOR).astype(np.float32)  # 0.4-4 m, on the grid
    d[rng.random(d.shape) < 0.2] = 0.0
    d[0, 0] = 1 / DEPTH_FACTOR  # the nearest valid reading: must stay valid when pushed down
    return d


def test_depth_image_normalization(depth):
    img = depth_to_image(depth)
    assert img.shape == (48, 64, 3) and np.array_equal(img[..., 0], img[..., 2])
    assert np.allclose(img[..., 0], depth / DEPTH_RANGE_M)
    u8 = depth_to_rgb_uint8(depth)
    assert u8.dtype == np.uint8 and np.all(u8[depth == 0] == 0)


@pytest.mark.parametrize("eps", [0.005, 0.05, 0.3])
def test_depth_attack_bound_invalid_and_grid(depth, eps):
    delta = np.random.default_rng(3).choice([-eps, eps], size=(48, 64, 3)).astype(np.float32)
    adv, stats = attack_depth(depth, lambda img: delta, eps)
    valid = depth > 0
    assert np.all(adv[~valid] == 0) and np.all(adv[valid] > 0)
    assert np.abs(adv - depth).max() <= eps * DEPTH_RANGE_M + 0.5 / DEPTH_FACTOR + 1e-6
    units = adv.astype(np.float64) * DEPTH_FACTOR
    assert np.allclose(units, np.rint(units), atol=1e-3)  # a 16-bit x5000 PNG can hold it
    assert stats["linf_m"] <= eps * DEPTH_RANGE_M + 0.5 / DEPTH_FACTOR + 1e-6 and stats["changed_frac"] > 0.5
    # The sign follows the channel mean: all three channels positive -> deeper.
    up = depth_delta_m(np.full((48, 64, 3), eps, np.float32), eps)
    assert np.all(apply_depth_perturbation(depth, up)[valid] > depth[valid])


def test_depth_attack_mask(depth):
    mask = np.zeros(depth.shape, bool)
    mask[:, :32] = True
    adv, _ = attack_depth(depth, lambda img: np.full((48, 64, 3), 0.05, np.float32), 0.05, mask)
    assert np.array_equal(adv[~mask], depth[~mask])
    assert np.all(adv[mask & (depth > 0)] > depth[mask & (depth > 0)])


def test_depth_attack_through_a_surrogate(model, depth):
    fgsm = FGSM(model, 0.05)

    def perturb(img):
        return (fgsm.perturbation(to_tensor(img))[0].permute(1, 2, 0).numpy())

    adv, stats = attack_depth(depth, perturb, 0.05)
    assert np.all(adv[depth == 0] == 0) and stats["changed_frac"] > 0.5


@pytest.mark.parametrize("k", [0.5, 2.0, 8.0])
def test_depth_budget_in_kinect_sigmas_bounds_every_pixel_by_its_own_noise(depth, k):
    delta = np.random.default_rng(4).choice([-0.05, 0.05], size=(48, 64, 3)).astype(np.float32)
    adv, stats = attack_depth(depth, lambda img: delta, 0.05, sigma_k=k)
    valid = depth > 0
    sigma = KINECT_SIGMA_COEF * depth.astype(np.float64) ** 2
    assert np.allclose(kinect_sigma(depth)[valid], sigma[valid]) and np.all(kinect_sigma(depth)[~valid] == 0)
    change = np.abs(adv.astype(np.float64) - depth)
    assert np.all(change[valid] <= k * sigma[valid] + 0.5 / DEPTH_FACTOR + 1e-6)  # k sigma(z), on the 16-bit grid
    assert np.all(adv[~valid] == 0)
    assert stats["budget_m"] == pytest.approx(float(np.mean(k * sigma[valid])), rel=1e-5)
    assert stats["linf_m"] == pytest.approx(change[valid].max())
    assert stats["linf_sigma"] == pytest.approx(float(np.max(change[valid] / kinect_sigma(depth)[valid])), rel=1e-5)
    # Far pixels move more than near ones: the budget follows the sensor's noise, not a fixed range.
    far, near = valid & (depth > 3), valid & (depth < 1) & (depth > 0.5)
    assert change[far].mean() > change[near].mean()


def test_depth_noise_control_has_the_attacks_budget(depth):
    from advslam.attacks.noise import sign_noise

    k = 2.0
    noise = sign_noise(48, 64, 0.05, seed=1)
    fgsm_like = np.full((48, 64, 3), 0.05, np.float32)
    _, s_noise = attack_depth(depth, lambda img: noise, 0.05, sigma_k=k)
    _, s_attack = attack_depth(depth, lambda img: fgsm_like, 0.05, sigma_k=k)
    assert s_noise["budget_m"] == s_attack["budget_m"]  # the same sigma_k: the same metres per pixel


def test_depth_sigma_in_the_config():
    from advslam.attacks.config import AttackConfig
    from advslam.errors import ConfigError

    cfg = AttackConfig(method="noise", eps=0.1, modality="depth", depth_sigma=2)
    assert "2sigma" in cfg.label and cfg.eps == 0.1  # the RGB eps is kept as given
    assert AttackConfig(method="noise", eps=0.1, modality="depth").label == "noise_eps0.1_all_depth_seed0"
    with pytest.raises(ConfigError, match="depth budget"):
        AttackConfig(method="noise", eps=0.1, depth_sigma=2)  # modality rgb
    with pytest.raises(ConfigError, match="sigma"):
        AttackConfig(method="noise", eps=0.1, modality="depth", depth_sigma=-1)


# ---- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kw,match", [
    ({"method": "fgsm", "eps": 0.0}, "eps=0.0"), ({"method": "fgsm", "eps": 1.5}, "eps=1.5"),
    ({"method": "pgd", "eps": 0.1, "steps": 0}, "steps=0"), ({"method": "pgd", "eps": 0.1, "alpha": 0.0}, "alpha=0.0"),
    ({"method": "pgd", "eps": 0.1, "alpha": -1.0}, "alpha=-1.0"), ({"method": "cw", "eps": 0.1}, "'cw'"),
    ({"method": "mifgsm", "eps": 0.1, "decay": -1.0}, "decay=-1.0"),
    ({"method": "pgd", "eps": 0.1, "momentum": 1}, "momentum"),
])
def test_bad_attack_parameters(model, kw, match):
    method, eps = kw.pop("method"), kw.pop("eps")
    with pytest.raises(AttackError, match=match):
        make_attack(model, method, eps, **kw)


def test_bad_noise_parameters():
    with pytest.raises(AttackError, match="block=0"):
        sign_noise(4, 4, 0.1, seed=0, block=0)
    with pytest.raises(AttackError, match="'mono'"):
        SignNoise(0.1, channels="mono")
    with pytest.raises(AttackError, match="eps=2"):
        sign_noise(4, 4, 2, seed=0)


def test_bad_surrogate_specs(tmp_path):
    with pytest.raises(AttackError, match="no_such_net"):
        load_surrogate("random:no_such_net")
    with pytest.raises(AttackError, match="'magic'"):
        load_surrogate("magic:thing")
    with pytest.raises(AttackError, match="missing.pth"):
        load_surrogate("timm:resnet18", weights=tmp_path / "missing.pth")


def test_attack_rejects_out_of_range_input(model):
    with pytest.raises(AttackError, match=r"\[0, 1\]"):
        FGSM(model, 0.1)(torch.full((1, 3, 8, 8), 2.0))


# ---- white box on the real pretrained MobileNetV2 --------------------------------------------------


def test_white_box_fgsm_and_targeted_pgd_on_tflite_mobilenet(shared, xyz_head):
    """The study's sanity check on its own surrogate: FGSM at 4/255 flips the top-1 and targeted PGD (k=10)
    reaches the target on >= 80% of the frames. A spread subset of the 150 frames keeps CPU time low; the
    full-sequence figure is in the attacks report."""
    from advslam.data.tum import TumSequence

    sur = load_surrogate(f"tflite:{shared(MOBILENET_V2)}", resolution="resize")
    seq = TumSequence(xyz_head)
    idx = list(range(0, len(seq), 19))  # 8 frames across the sequence
    x = to_tensor(np.stack([seq[i].rgb for i in idx]))
    with torch.no_grad():
        clean = sur(x).argmax(1)
        flipped = (sur(FGSM(sur, 4 / 255)(x)).argmax(1) != clean).float().mean().item()
        target = torch.tensor([target_label(sur.num_classes, 0, i) for i in idx])
        assert (target > 0).all()
        adv = PGD(sur, 4 / 255, alpha=1 / 255, steps=10)(x, target)  # attacks enable grad themselves
        reached = (sur(adv).argmax(1) == target).float().mean().item()
    assert flipped >= 0.8
    assert reached >= 0.8


def test_target_labels_skip_background():
    labels = [target_label(1001, 5, i) for i in range(3000)]
    assert min(labels) == 1 and max(labels) == 1000
    assert labels == [target_label(1001, 5, i) for i in range(3000)]  # seeded by (seed, frame index)
    assert labels != [target_label(1001, 6, i) for i in range(3000)]
    assert min(target_label(1000, 5, i) for i in range(3000)) == 0


def test_image_distance_reports_scikit_images_ssim(xyz_head):
    import cv2
    from skimage.metrics import structural_similarity

    from advslam.attacks.apply import image_distance
    from advslam.data.tum import TumSequence

    rng = np.random.default_rng(3)
    clean = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    adv = apply_perturbation(clean, sign_noise(48, 64, 0.05, seed=1, channels="shared"))
    same, moved = image_distance(clean, clean), image_distance(clean, adv)
    assert same["ssim"] == 1.0 and same["psnr_db"] == float("inf")
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (clean, adv)]
    assert moved["ssim"] == pytest.approx(structural_similarity(*grey, data_range=255), abs=1e-6)
    assert moved["ssim"] < 1.0
    # on real frames, at the study's smallest and largest budgets: scikit-image's number to 1e-6
    for frame in TumSequence(xyz_head, max_frames=2):
        for eps in (0.005, 0.3):
            adv = apply_perturbation(frame.rgb, sign_noise(480, 640, eps, seed=frame.index, channels="shared"))
            grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (frame.rgb, adv)]
            assert image_distance(frame.rgb, adv)["ssim"] == pytest.approx(
                structural_similarity(*grey, data_range=255), abs=1e-6)
    assert moved["linf"] <= 0.05 + 0.5 / 255 + 1e-9
