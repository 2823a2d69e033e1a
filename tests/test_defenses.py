"""Input defenses (:mod:`advslam.defenses`): each equals its library's output on a real frame, the spec parser
names a bad spec and the choices, BPDA's gradient is the identity where it should be, the blur's attacker copy
is the blur, EOT averages over the draws it states, the SLAM's input stage defends every frame, and an adaptive
attack runs through the defense while a non-adaptive one does not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from advslam.data.tum import TumSequence
from advslam.defenses import DEFENSES, parse_defense
from advslam.errors import ConfigError


@pytest.fixture(scope="module")
def rgb(xyz_head) -> np.ndarray:
    return next(iter(TumSequence(xyz_head, max_frames=1))).rgb


def test_each_defense_is_its_librarys_output(rgb):
    from PIL import Image, ImageOps

    ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 75])
    assert ok and np.array_equal(parse_defense("jpeg:75").apply(rgb), cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
    assert np.array_equal(parse_defense("median:3").apply(rgb), cv2.medianBlur(rgb, 3))
    assert np.array_equal(parse_defense("bits:4").apply(rgb), np.asarray(ImageOps.posterize(Image.fromarray(rgb), 4)))
    assert np.array_equal(parse_defense("blur:1.5").apply(rgb),
                          cv2.GaussianBlur(rgb, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT_101))
    noisy = parse_defense("noise:4").apply(rgb, np.random.default_rng(7))
    expect = np.clip(np.rint(rgb + np.random.default_rng(7).normal(0, 4, rgb.shape)), 0, 255).astype(np.uint8)
    assert np.array_equal(noisy, expect) and noisy.dtype == np.uint8
    both = parse_defense("jpeg:75+median:3")
    assert both.spec == "jpeg:75+median:3"
    assert np.array_equal(both.apply(rgb), cv2.medianBlur(parse_defense("jpeg:75").apply(rgb), 3))
    assert set(DEFENSES) == {"jpeg", "median", "bits", "blur", "noise"}


@pytest.mark.parametrize("spec, match", [
    ("jpg:75", "unknown stage 'jpg'; choose from jpeg:QUALITY, median:K"),
    ("jpeg:abc", "stage 'jpeg:abc' needs jpeg:QUALITY"),
    ("jpeg:0", "jpeg quality must be a whole number in 1..100"),
    ("median:4", "and odd"),
    ("bits:8", "bit depth"),
    ("jpeg:75+blur", "stage 'blur' needs blur:SIGMA"),
])
def test_a_bad_spec_is_one_message_naming_it_and_the_choices(spec, match):
    with pytest.raises(ConfigError, match=match) as info:
        parse_defense(spec)
    assert repr(spec) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=match):  # the SLAM's config checks it before any run
        from advslam.slam.config import SlamConfig

        SlamConfig(defense=spec)


@pytest.mark.parametrize("spec", ["jpeg:75", "median:3", "bits:3"])
def test_bpda_is_the_true_defense_forward_and_the_identity_backward(rgb, spec):
    d = parse_defense(spec)
    x = torch.from_numpy(rgb[:64, :96].copy()).permute(2, 0, 1)[None].float().div(255).requires_grad_(True)
    y = d.forward(x)
    assert torch.allclose(y, torch.from_numpy(d.apply(rgb[:64, :96].copy())).permute(2, 0, 1)[None].float() / 255,
                          atol=1e-6)
    w = torch.randn_like(x)
    (grad,) = torch.autograd.grad((y * w).sum(), x)
    assert torch.equal(grad, w)  # straight through


def test_the_blurs_attacker_copy_is_the_blur_and_differentiable(rgb):
    d = parse_defense("blur:1")
    x = torch.from_numpy(rgb.copy()).permute(2, 0, 1)[None].float().div(255).requires_grad_(True)
    y = d.forward(x)
    exact = torch.from_numpy(d.apply(rgb)).permute(2, 0, 1)[None].float() / 255
    assert (y.detach() - exact).abs().max() <= 1.0 / 255 + 1e-6  # 8-bit rounding apart
    (grad,) = torch.autograd.grad(y[0, 0, 100, 100], x)
    assert grad[0, 0, 100, 100] < 1 and (grad != 0).sum() > 9  # spread over the kernel, not the identity


def test_eot_averages_the_loss_over_the_draws_it_states():
    from advslam.defenses.adaptive import DefendedSurrogate

    class Mean(torch.nn.Module):
        spec, weights_id, resolution = "test:mean", "w", "native"
        seen: list = []

        def cache_key(self):
            return "mean"

        def prepare(self, x, target=None):
            return None

        def loss(self, x, ctx):
            self.seen.append(x.detach().clone())
            return x.mean(dim=(1, 2, 3))

    inner = Mean()
    sur = DefendedSurrogate(inner, parse_defense("noise:8"), eot=5, seed=1)
    x = torch.full((2, 3, 16, 16), 0.5)
    sur.prepare(x)
    inner.seen.clear()
    out = sur.loss(x, None)
    assert len(inner.seen) == 5 and sur.draws == 5 and out.shape == (2,)
    assert torch.allclose(out, torch.stack([s.mean(dim=(1, 2, 3)) for s in inner.seen]).mean(0))
    assert not torch.equal(inner.seen[0], inner.seen[1])  # five different draws
    again = sur.loss(x, None)  # the next step draws afresh
    assert not torch.equal(out, again)
    plain = DefendedSurrogate(inner, parse_defense("jpeg:75"), eot=5)
    assert plain.eot == 1 and "eot" not in plain.spec  # a deterministic defense needs one draw
    assert sur.cache_key() != DefendedSurrogate(inner, parse_defense("noise:8"), eot=6, seed=1).cache_key()


def test_the_slams_input_stage_defends_every_frame_and_a_clean_run_says_what_it_costs(xyz_head, tmp_path):
    from advslam.attacks.config import AttackConfig
    from advslam.study.experiment import run_experiment

    kw = dict(features="orb", max_frames=6, progress=False)
    clean = run_experiment(xyz_head, AttackConfig(), tmp_path / "clean", **kw)
    jpeg = run_experiment(xyz_head, AttackConfig(), tmp_path / "jpeg", slam_overrides={"defense": "jpeg:50"}, **kw)
    assert jpeg.run["params"] != clean.run["params"]  # another system: another run key
    assert "jpeg:50" in str(jpeg.run["params"])
    assert jpeg.metrics["ate_rmse_se3_m"] != clean.metrics["ate_rmse_se3_m"]  # the SLAM saw other images
    with pytest.raises(ConfigError, match="has none: give --defense"):
        run_experiment(xyz_head, AttackConfig(method="fgsm", surrogate="tflite:mobilenet_v2_1.0_224_quant",
                                              resolution="resize", adaptive=True), tmp_path / "x", **kw)
    assert not (tmp_path / "x").exists()


def test_an_adaptive_attack_differs_from_the_non_adaptive_one(xyz_head, tmp_path, monkeypatch):
    from advslam.attacks.config import AttackConfig
    from advslam.study.experiment import run_experiment

    monkeypatch.setenv("ADVSLAM_CACHE", str(tmp_path / "cache"))
    kw = dict(features="orb", max_frames=3, progress=False, slam_overrides={"defense": "blur:1"})
    base = dict(method="fgsm", surrogate="tflite:mobilenet_v2_1.0_224_quant", resolution="resize", eps=0.05)
    plain = run_experiment(xyz_head, AttackConfig(**base), tmp_path / "plain", **kw)
    adaptive = run_experiment(xyz_head, AttackConfig(**base, adaptive=True), tmp_path / "adaptive", **kw)
    assert adaptive.run["summary"]["gradients"] == plain.run["summary"]["gradients"] == 3
    # through the blur the gradient, and so FGSM's signs, are others
    import pandas as pd

    a, p = (pd.read_csv(r.out_dir / "attack.csv") for r in (adaptive, plain))
    assert a["ssim"].tolist() != p["ssim"].tolist()
    with pytest.raises(ConfigError, match="no gradient to take through a defense"):
        AttackConfig(method="noise", adaptive=True)


def test_the_summary_judges_each_attacker_against_noise_under_the_same_defense_and_states_the_clean_cost():
    import pandas as pd

    from advslam.study import defended as d

    rows = []
    for spec, lost, inl in (("none", {d.WHITE_BOX: 80.0, d.TRANSFER: 0.0}, 300.0), ("jpeg:75", {d.WHITE_BOX: 10.0,
                            d.TRANSFER: 0.0, d.ADAPTIVE: 70.0}, 280.0)):
        for s in range(5):
            rows.append({"defense": spec, "attacker": d.CLEAN, "seed": s, "median_inliers": inl, "lost_pct": 0.0,
                         "ate_rmse_se3_m": 0.010 if spec == "none" else 0.012})
            rows.append({"defense": spec, "attacker": d.NOISE, "seed": s, "median_inliers": inl - 20 - s,
                         "lost_pct": 0.0, "ate_rmse_se3_m": 0.011})
            for name, pct in lost.items():
                rows.append({"defense": spec, "attacker": name, "seed": s, "median_inliers": 300.0 - 3 * pct - s,
                             "lost_pct": pct + s, "ate_rmse_se3_m": 0.02})
    summary = d.summarize(pd.DataFrame(rows)).set_index(["defense", "attacker"])
    assert summary.loc[("jpeg:75", d.CLEAN), "clean_ate_change_m"] == pytest.approx(0.002)
    assert summary.loc[("jpeg:75", d.CLEAN), "clean_inliers_change"] == pytest.approx(-20.0)
    assert summary.loc[("jpeg:75", d.ADAPTIVE), "verdict"] == "smaller"  # fewer inliers than noise: it works
    assert summary.loc[("none", d.WHITE_BOX), "lost_pct_mean"] == pytest.approx(82.0)
    lines = d.sentences(summary.reset_index(), "seq", steps=10, eot=None)
    assert len(lines) == 2 and "defense jpeg:75 (5 seeds): clean cost +0.0020 m ATE RMSE, -20 median inliers" in lines[1]
    assert "adaptive white box 72.0 % LOST" in lines[1] and "PGD-10 with random start through the defense" in lines[1]
    (advice,) = d.defender_lines(summary.reset_index())
    assert "jpeg:75: the adaptive white box loses 72.0 % of frames (undefended, the white box: 82.0 %)" in advice
