"""Surrogate loading: the kinds registry, feature-network surrogates, timm offline behaviour, spec and device
errors, random baselines, the FGSM fusing capability."""

from __future__ import annotations

import pytest
import torch

import advslam.attacks.feature_surrogate as fs
import advslam.attacks.timm_surrogate as timm_surrogate
from advslam.attacks.feature_losses import feature_surrogate
from advslam.attacks.surrogates import SURROGATE_HELP, SURROGATE_KINDS, check_device, load_surrogate
from advslam.attacks.timm_surrogate import OFFLINE_HINT
from advslam.data.tum import TumSequence
from advslam.errors import AttackError


@pytest.fixture(scope="module")
def frame(xyz_head) -> torch.Tensor:
    rgb = TumSequence(xyz_head, max_frames=1)[0].rgb
    return torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0


def _ascend(sur, x0, ctx, steps=3, eps=8 / 255, alpha=2 / 255):
    x = x0.clone()
    for _ in range(steps):
        x.requires_grad_(True)
        (g,) = torch.autograd.grad(sur.loss(x, ctx).sum(), x)
        x = (x0 + (x.detach() + alpha * g.sign() - x0).clamp(-eps, eps)).clamp(0, 1)
    return x


@pytest.mark.parametrize("name", ["xfeat", "aliked", "disk"])
def test_feature_loss_rises_under_ascent(frame, name):
    torch.manual_seed(0)
    # ALIKED and DISK take ~10-20 s per full-frame backward on 2 CPU cores: a real 128x192 crop keeps this fast.
    x0 = frame if name == "xfeat" else frame[..., 176:304, 224:416].contiguous()
    sur = feature_surrogate(name, top_k=256)
    assert sur.spec == f"feature:{name}" and len(sur.weights_id) == 64
    ctx = sur.prepare(x0)
    assert ctx["keypoints"].shape == (1, 256, 2)
    x = x0.clone().requires_grad_(True)
    clean = sur.loss(x, ctx)
    assert clean.shape == (1,) and abs(float(clean.detach())) < 1e-4  # both terms are 0 on the clean frame
    clean.sum().backward()
    assert x.grad.abs().sum() > 0
    x_adv = _ascend(sur, x0, ctx)
    with torch.no_grad():
        attacked = sur.loss(x_adv, ctx)
    assert float(attacked) > 0.1, f"{name}: loss {float(attacked):.4f} after 3 ascent steps"


def test_xfeat_dense_maps_equal_the_package(frame):
    sur = feature_surrogate("xfeat")
    with torch.no_grad():
        feats, _, reliability = sur.adapter.net(frame)
        _, rel, desc = sur.adapter.dense(frame)
    torch.testing.assert_close(desc, feats)
    torch.testing.assert_close(rel, reliability)


def test_feature_errors(monkeypatch, tmp_path, frame):
    with pytest.raises(AttackError, match="'sift'"):
        load_surrogate("feature:sift")
    with pytest.raises(AttackError, match="resize"):
        load_surrogate("feature:xfeat", resolution="resize")
    sur = feature_surrogate("xfeat", top_k=8)
    with pytest.raises(AttackError, match="targeted"):
        sur.prepare(frame, target=torch.tensor([3]))
    missing = tmp_path / "xfeat.pt"
    monkeypatch.setattr(fs, "_weights_path", lambda name: missing)
    with pytest.raises(AttackError, match="xfeat.pt"):
        load_surrogate("feature:xfeat")


def test_spec_errors_name_the_value():
    with pytest.raises(AttackError, match="'onnx'"):
        load_surrogate("onnx:foo")
    with pytest.raises(AttackError, match="KIND:ARG"):
        load_surrogate("mobilenetv2_100")
    with pytest.raises(AttackError, match="'no_such_net_v9'"):
        load_surrogate("random:no_such_net_v9")
    with pytest.raises(AttackError, match="'no_such_net_v9'"):
        load_surrogate("timm:no_such_net_v9")


def _no_cache(monkeypatch):
    import huggingface_hub
    from huggingface_hub import constants

    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: None)
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: "/nonexistent-torch-hub")


def test_timm_offline_fails_before_touching_the_hub(monkeypatch):
    import timm

    _no_cache(monkeypatch)
    monkeypatch.setattr(timm_surrogate, "_hub_reachable", lambda url, timeout=2.0: False)

    def no_hub(*args, **kwargs):
        raise AssertionError("timm.create_model reached: the hub retries would run")

    monkeypatch.setattr(timm, "create_model", no_hub)
    with pytest.raises(AttackError) as info:
        load_surrogate("timm:mobilenetv2_100")
    assert OFFLINE_HINT in str(info.value) and "unreachable" in str(info.value)


def test_timm_honours_hf_hub_offline(monkeypatch):
    from huggingface_hub import constants

    _no_cache(monkeypatch)
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(AttackError, match="HF_HUB_OFFLINE"):
        load_surrogate("timm:mobilenetv2_100")


def test_hub_probe_is_a_bounded_connect():
    # Port 9 on localhost is closed: the probe must say so rather than hang or raise.
    assert timm_surrogate._hub_reachable("https://127.0.0.1:9", timeout=0.5) is False


def test_timm_loads_cached_weights_from_disk(monkeypatch, tmp_path):
    import huggingface_hub
    import timm

    torch.manual_seed(1)
    ref = timm.create_model("mobilenetv2_100", pretrained=False)
    ckpt = tmp_path / "pytorch_model.bin"
    torch.save(ref.state_dict(), ckpt)
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache",
                        lambda repo, f, **k: str(ckpt) if f == "pytorch_model.bin" else None)
    monkeypatch.setattr(timm_surrogate, "_hub_reachable", lambda *a, **k: pytest.fail("probed despite a cache hit"))
    sur = load_surrogate("timm:mobilenetv2_100")
    torch.testing.assert_close(sur.net.classifier.weight, ref.classifier.weight)


@pytest.mark.parametrize("arch", ["mobilenetv2_100", "densenet121", "inception_resnet_v2"])
def test_random_classifiers_native_and_resize(arch):
    x = torch.rand(1, 3, 480, 640, generator=torch.Generator().manual_seed(0))
    sur = load_surrogate(f"random:{arch}", resolution="native", seed=3)
    assert sur.weights_id == "random-seed:3"
    keys = set()
    for res in ("native", "resize"):
        sur.resolution = res  # same weights, other policy (building inception_resnet_v2 twice costs seconds)
        keys.add(sur.cache_key())
        with torch.no_grad():
            assert sur(x).shape == (1, 1000)
    assert len(keys) == 2


def test_random_weights_follow_the_seed():
    a, b, c = (load_surrogate("random:mobilenetv2_100", seed=s) for s in (3, 3, 4))
    torch.testing.assert_close(next(a.parameters()), next(b.parameters()))
    assert not torch.equal(next(a.parameters()), next(c.parameters()))


class _Probe(torch.nn.Module):
    """A stand-in surrogate recording the arguments its builder got."""

    def __init__(self, *args):
        super().__init__()
        self.args = args
        self.w = torch.nn.Parameter(torch.zeros(1))


def test_kinds_registry_dispatches_and_names_every_kind(monkeypatch):
    from dataclasses import replace

    assert SURROGATE_HELP == ", ".join(f"{k}:{kind.arg}" for k, kind in SURROGATE_KINDS.items())
    for name, kind in list(SURROGATE_KINDS.items()):
        monkeypatch.setitem(SURROGATE_KINDS, name, replace(kind, build=lambda *a, _n=name: _Probe(_n, *a)))
    for name in SURROGATE_KINDS:
        sur = load_surrogate(f"{name}:thing", resolution="resize", weights="w.pt", seed=7)
        assert sur.args == (name, "thing", "resize", "w.pt", 7)
        assert not sur.w.requires_grad and not sur.training
    for bad in ("magic:thing", "no-colon"):
        with pytest.raises(AttackError) as info:
            load_surrogate(bad)
        assert SURROGATE_HELP in str(info.value)
    with pytest.raises(AttackError, match="'sideways'"):
        load_surrogate("random:mobilenetv2_050", resolution="sideways")


def _no_builds(monkeypatch):
    from dataclasses import replace

    for name, kind in list(SURROGATE_KINDS.items()):
        monkeypatch.setitem(SURROGATE_KINDS, name,
                            replace(kind, build=lambda *a: pytest.fail("built a surrogate for a bad device")))


def test_cuda_without_a_gpu_fails_before_any_work(monkeypatch):
    _no_builds(monkeypatch)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(AttackError, match="'cuda'.*no CUDA GPU.*cpu"):
        load_surrogate("random:mobilenetv2_050", device="cuda")
    with pytest.raises(AttackError, match="'gpu0'.*cpu or cuda"):
        load_surrogate("random:mobilenetv2_050", device="gpu0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(AttackError, match="'cuda:3'.*1 CUDA GPU"):
        load_surrogate("random:mobilenetv2_050", device="cuda:3")
    assert check_device("cuda:0") == torch.device("cuda:0") and check_device("cpu") == torch.device("cpu")
    assert check_device("auto") == torch.device("cuda")  # auto: the GPU when there is one ...
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert check_device("auto") == torch.device("cpu")  # ... else the CPU


def test_fgsm_fuses_only_surrogates_declaring_the_capability(model):
    from advslam.attacks.fgsm import FGSM
    from advslam.attacks.surrogate_base import Classifier

    class Negated(Classifier):
        def loss(self, x, ctx):
            return -super().loss(x, ctx)

    negated = Negated(model.net, model.spec, model.weights_id, model.mean.flatten().tolist(),
                      model.std.flatten().tolist(), model.input_size, model.num_classes)
    assert model.top1_cross_entropy and not negated.top1_cross_entropy
    assert not feature_surrogate("xfeat", top_k=8).top1_cross_entropy
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    stock = FGSM(model, 0.05).gradient_sign(x)
    assert stock.abs().sum() > 0
    # An overridden loss must be used, not bypassed by the fused single pass.
    assert torch.equal(FGSM(negated, 0.05).gradient_sign(x), -stock)


@pytest.mark.parametrize("name", ["xfeat", "aliked", "disk"])
def test_match_loss_spec_key_and_ascent(frame, name):
    """feature:NAME:match: its own spec and cache key, a content-seeded draw, and a loss that PGD raises."""
    from advslam.attacks.matchloss import MatchSurrogate

    x0 = frame[..., 176:304, 224:416].contiguous()  # a real crop: ALIKED/DISK backward cost
    sur = load_surrogate(f"feature:{name}:match")
    assert isinstance(sur, MatchSurrogate) and sur.spec == f"feature:{name}:match"
    assert sur.cache_key() != load_surrogate(f"feature:{name}").cache_key()
    assert sur.cache_key() != MatchSurrogate(name, sur.adapter, sur.weights_id, shift=4.0).cache_key()
    ctx = sur.prepare(x0)
    again = sur.prepare(x0.clone())
    torch.testing.assert_close(ctx["twins"], again["twins"])  # same content, same draw
    other = sur.prepare(x0.flip(-1).contiguous())
    assert not torch.equal(ctx["twins"], other["twins"])
    step = (ctx["twins"] - ctx["keypoints"]).norm(dim=-1)
    margin, size = sur.border + sur.shift, torch.tensor([x0.shape[-1], x0.shape[-2]]) - 1
    inside = ((ctx["keypoints"] >= margin) & (ctx["keypoints"] <= size - margin)).all(-1)  # never clamped
    assert inside.any()
    assert (step[inside] >= sur.shift / 2 - 1).all()  # displaced beyond PnP's 3 px (rounded to pixels)
    with torch.no_grad():
        clean = float(sur.loss(x0, ctx))
    x_adv = _ascend(sur, x0, ctx)
    with torch.no_grad():
        assert float(sur.loss(x_adv, ctx)) > clean


def test_feature_loss_errors():
    with pytest.raises(AttackError, match="'nope'"):
        load_surrogate("feature:xfeat:nope")
    assert load_surrogate("feature:xfeat").cache_key() == load_surrogate("feature:xfeat:clean").cache_key()
