"""The transfer ladder's surrogates (issue 11 item 2): ``ensemble:SPEC+SPEC`` is the mean of its members'
losses, ``midlayer:SPEC@LAYER`` disrupts an intermediate feature map (0 on the clean frame, rising under PGD),
and a feature network other than the front end's (ALIKED, DISK) attacks an XFeat SLAM run end to end."""

from __future__ import annotations

import csv

import pytest
import torch

from advslam.attacks.config import AttackConfig
from advslam.attacks.pgd import PGD
from advslam.attacks.surrogates import load_surrogate
from advslam.data.tum import TumSequence
from advslam.errors import AttackError
from advslam.study.experiment import run_experiment

V2, V1 = "tflite:mobilenet_v2_1.0_224_quant", "tflite:mobilenet_v1_0.75_192_quant"


@pytest.fixture(scope="module")
def crop(xyz_head) -> torch.Tensor:
    """A real 160x224 crop of the first fr1_xyz frame (full frames cost more, the arithmetic is the same)."""
    rgb = TumSequence(xyz_head, max_frames=1)[0].rgb
    return (torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0)[..., 160:320, 208:432].contiguous()


@pytest.fixture(scope="module")
def tflite_models(shared):
    shared("models/imagenet/mobilenet_v2_1.0_224_quant.tflite")
    shared("models/imagenet/mobilenet_v1_0.75_192_quant.tflite")


@pytest.mark.parametrize("resolution", ["native", "resize"])
def test_ensemble_loss_is_the_mean_of_its_members(tflite_models, crop, resolution):
    ens = load_surrogate(f"ensemble:{V2}+{V1}", resolution=resolution)
    members = [load_surrogate(s, resolution=resolution) for s in (V2, V1)]
    x = (crop + 0.02 * torch.randn(crop.shape, generator=torch.Generator().manual_seed(0))).clamp(0, 1)
    with torch.no_grad():
        got = ens.loss(x, ens.prepare(crop))
        want = torch.stack([m.loss(x, m.prepare(crop)) for m in members]).mean(0)
    assert got.shape == (1,) and float(got) > 0
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
    assert ens.num_classes == members[0].num_classes
    # Targeted: every member gets the target.
    t = torch.tensor([7])
    with torch.no_grad():
        got_t = ens.loss(x, ens.prepare(crop, t))
        want_t = torch.stack([m.loss(x, m.prepare(crop, t)) for m in members]).mean(0)
    torch.testing.assert_close(got_t, want_t, atol=1e-6, rtol=0)


def test_ensemble_cache_keys_and_errors(tflite_models):
    ens = load_surrogate(f"ensemble:{V2}+{V1}")
    keys = {ens.cache_key(), load_surrogate(f"ensemble:{V1}+{V2}").cache_key(),
            load_surrogate(f"ensemble:{V2}+{V1}", resolution="resize").cache_key(),
            load_surrogate(V2).cache_key(), load_surrogate(V1).cache_key()}
    assert len(keys) == 5
    assert ens.cache_key() == load_surrogate(f"ensemble:{V2}+{V1}").cache_key()  # deterministic
    with pytest.raises(AttackError, match="two or more"):
        load_surrogate(f"ensemble:{V2}")
    with pytest.raises(AttackError, match="two or more"):
        load_surrogate(f"ensemble:{V2}+")
    mixed = load_surrogate(f"ensemble:{V2}+feature:xfeat")
    assert mixed.num_classes is None
    with pytest.raises(AttackError, match="targeted"):
        mixed.prepare(torch.zeros(1, 3, 64, 64), torch.tensor([1]))


@pytest.mark.parametrize("spec", [f"midlayer:{V2}@expanded_conv_6/", f"midlayer:{V1}@Conv2d_6_pointwise/",
                                  f"midlayer:{V2}"])
def test_midlayer_loss_is_zero_at_clean_and_rises_under_pgd(tflite_models, crop, spec):
    sur = load_surrogate(spec)
    ctx = sur.prepare(crop)
    assert ctx["features"].ndim == 4  # a spatial map, not logits
    with torch.no_grad():
        assert float(sur.loss(crop, ctx)) == 0.0
        before = float(sur.loss(PGD(sur, 8 / 255, steps=1)(crop), ctx))
        after = float(sur.loss(PGD(sur, 8 / 255, steps=5)(crop), ctx))
    assert 0 < before < after


def test_midlayer_layers_keys_and_errors(tflite_models):
    by_name = load_surrogate(f"midlayer:{V2}@expanded_conv_6/")
    assert by_name.layer.startswith("ops.")
    same = load_surrogate(f"midlayer:{V2}@{by_name.layer.split('.')[1]}")  # the op number of that block
    assert same.cache_key() == by_name.cache_key()
    keys = {by_name.cache_key(), load_surrogate(f"midlayer:{V2}@expanded_conv_3/").cache_key(),
            load_surrogate(V2).cache_key(), load_surrogate(f"midlayer:{V1}@Conv2d_6_pointwise/").cache_key()}
    assert len(keys) == 4
    with pytest.raises(AttackError, match="no_such_layer"):
        load_surrogate(f"midlayer:{V2}@no_such_layer")
    with pytest.raises(AttackError, match="ops 0"):
        load_surrogate(f"midlayer:{V2}@9999")
    with pytest.raises(AttackError, match="needs a classifier"):
        load_surrogate("midlayer:feature:xfeat@x")
    with pytest.raises(AttackError, match="targeted"):
        by_name.prepare(torch.zeros(1, 3, 64, 64), torch.tensor([1]))


@pytest.mark.parametrize("net", ["aliked", "disk"])
def test_feature_surrogate_attacks_an_xfeat_run(xyz_head, tmp_path, net):
    """Transfer between feature networks: feature:NAME perturbs the frames an XFeat SLAM run sees."""
    cfg = AttackConfig(method="fgsm", surrogate=f"feature:{net}", eps=0.03)
    res = run_experiment(xyz_head, cfg, tmp_path / net, features="xfeat", max_frames=3, progress=False)
    with open(res.out_dir / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 and all(r["n_inliers"] != "" for r in rows)
    assert len(res.attack_rows) == 3 and all(0 < r["linf"] <= 0.03 + 0.5 / 255 for r in res.attack_rows)
