"""The perturbation bank: derived budgets, reuse without gradients, keys, corruption, resume, CLI."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch

from advslam.attacks.bank import PerturbationBank, frame_generator
from advslam.attacks.base import STUDY_EPS, to_tensor
from advslam.attacks.fgsm import FGSM
from advslam.attacks.pgd import PGD
from advslam.attacks.surrogates import load_surrogate
from advslam.errors import AttackError


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8) for _ in range(5)]


def test_fgsm_one_gradient_per_frame_serves_every_eps(model, frames, tmp_path):
    bank = PerturbationBank(model, cache_root=tmp_path, batch_size=2)
    stats = bank.build(frames, "fgsm", STUDY_EPS, progress=False)
    assert stats["gradients"] == len(frames) and stats["computed"] == len(frames)
    assert len(list(tmp_path.rglob("*.npz"))) == len(frames)
    sign = FGSM(model, 0.1).gradient_sign(to_tensor(frames[3]))[0].permute(1, 2, 0).numpy()
    for eps in STUDY_EPS:
        d = bank.perturbation(frames[3], "fgsm", eps, frame_index=3)
        assert d.dtype == np.float32 and d.shape == frames[3].shape
        assert np.array_equal(d, sign.astype(np.float32) * np.float32(eps))
    # Same adversarial image as the attack run directly.
    direct = FGSM(model, 0.05)(to_tensor(frames[3]))[0].permute(1, 2, 0).numpy()
    via_bank = np.clip(frames[3] / 255.0 + bank.perturbation(frames[3], "fgsm", 0.05), 0, 1)
    assert np.allclose(via_bank, direct, atol=1e-6)
    # A second build and every lookup computed nothing.
    before = bank.stats["gradients"]
    again = bank.build(frames, "fgsm", STUDY_EPS, progress=False)
    assert again["gradients"] == 0 and again["hits"] == len(frames) and bank.stats["gradients"] == before


def test_zero_gradients_keep_sign_zero(tmp_path):
    class HalfBlind(torch.nn.Module):
        """A loss that ignores the right half of the image."""

        spec, num_classes = "test:halfblind", 2

        def cache_key(self):
            return "halfblind"

        def prepare(self, x, target=None):
            return None

        def loss(self, x, ctx):
            return (x[..., : x.shape[-1] // 2] ** 2).sum(dim=(1, 2, 3))

    rgb = np.full((8, 8, 3), 100, np.uint8)
    d = PerturbationBank(HalfBlind(), cache_root=tmp_path).perturbation(rgb, "fgsm", 0.1)
    assert np.all(d[:, :4] == np.float32(0.1)) and np.all(d[:, 4:] == 0)


def test_pgd_entries_match_the_attack_and_key_on_parameters(model, frames, tmp_path):
    bank = PerturbationBank(model, cache_root=tmp_path, batch_size=3)
    kw = dict(steps=2, alpha=0.01, targeted=True, random_start=True, seed=9)
    stats = bank.build(frames, "pgd", [0.03, 0.05], progress=False, **kw)
    assert stats["gradients"] == 2 * 2 * len(frames) and stats["computed"] == 2 * len(frames)
    d = bank.perturbation(frames[2], "pgd", 0.05, frame_index=2, **kw)
    assert bank.stats["gradients"] == stats["gradients"]  # served from the bank
    assert np.abs(d).max() <= 0.05
    from advslam.attacks.seeds import target_label

    target = torch.tensor([target_label(model.num_classes, 9, 2)])
    x = to_tensor(frames[2])
    direct = PGD(model, 0.05, alpha=0.01, steps=2, random_start=True).perturbation(
        x, target, [frame_generator(9, 2)])[0].permute(1, 2, 0).numpy()
    # float16 storage; a near-zero gradient may round to another sign in a batch of 3 than alone
    close = np.abs(d - direct) <= 2e-4
    assert close.mean() > 0.999
    # Every parameter that changes the result changes the key (new gradients); the frame index does too,
    # because it seeds the target and the random start (one seed for both).
    for change in ({"steps": 3}, {"alpha": 0.02}, {"seed": 10}, {"random_start": False},
                   {"targeted": False}):
        n = bank.stats["gradients"]
        bank.perturbation(frames[2], "pgd", 0.05, frame_index=2, **{**kw, **change})
        assert bank.stats["gradients"] > n, change
    n = bank.stats["gradients"]
    bank.perturbation(frames[2], "pgd", 0.05, frame_index=3, **kw)
    assert bank.stats["gradients"] > n


def test_a_warm_started_pgd_stays_in_the_ball_and_chains_its_keys(model, frames, tmp_path):
    bank = PerturbationBank(model, cache_root=tmp_path)
    kw = dict(steps=2, alpha=0.01, random_start=True, warm_start=True, seed=3)
    eps = 0.05
    chain, prev = [], None
    for i, f in enumerate(frames):
        prev = bank.entry(f, "pgd", eps, frame_index=i, init=prev, **kw)
        chain.append(prev)
        assert np.abs(prev[0]).max() <= eps + 1e-6  # the start is projected too
        x = f / 255.0
        assert (x + prev[0] >= -2e-4).all() and (x + prev[0] <= 1 + 2e-4).all()  # float16 storage
    # The first frame has no start to warm: the cold attack's (random start, same seed) to the float16 bit.
    cold = bank.perturbation(frames[0], "pgd", eps, frame_index=0, steps=2, alpha=0.01, random_start=True, seed=3)
    assert np.abs(chain[0][0] - cold).max() <= 2e-4
    # Frame 1 started from frame 0's perturbation: the same PGD from that start, directly.
    start = torch.from_numpy(chain[0][0]).permute(2, 0, 1)[None]
    direct = PGD(model, eps, alpha=0.01, steps=2, random_start=True).perturbation(
        to_tensor(frames[1]), None, [frame_generator(3, 1)], start)[0].permute(1, 2, 0).numpy()
    assert (np.abs(chain[1][0] - direct) <= 2e-4).mean() > 0.999
    # A frame's key names its start: another history, another entry; the same history is read back.
    other = bank.entry(frames[1], "pgd", eps, frame_index=1, init=None, **kw)
    assert other[1] != chain[1][1]
    n = bank.stats["gradients"]
    again, prev = [], None
    for i, f in enumerate(frames):
        prev = bank.entry(f, "pgd", eps, frame_index=i, init=prev, **kw)
        again.append(prev[1])
    assert again == [k for _, k in chain] and bank.stats["gradients"] == n
    with pytest.raises(AttackError, match="no start to warm"):
        FGSM(model, 0.1)(to_tensor(frames[0]), init=torch.zeros(1, 3, 48, 64))


def test_keys_depend_on_frame_content_and_surrogate(model, frames, tmp_path):
    bank = PerturbationBank(model, cache_root=tmp_path)
    bank.perturbation(frames[0], "fgsm", 0.1)
    changed = frames[0].copy()
    changed[0, 0, 0] ^= 1
    bank.perturbation(changed, "fgsm", 0.1)
    assert bank.stats["gradients"] == 2
    other = PerturbationBank(load_surrogate("random:mobilenetv2_050", seed=1), cache_root=tmp_path)
    other.perturbation(frames[0], "fgsm", 0.1)
    assert other.stats["gradients"] == 1 and other.root != bank.root


@pytest.mark.parametrize("damage", ["truncate", "garbage", "payload", "shape"])
def test_corrupt_entries_are_detected_and_recomputed(model, frames, tmp_path, caplog, damage):
    bank = PerturbationBank(model, cache_root=tmp_path)
    good = bank.perturbation(frames[1], "fgsm", 0.1)
    (path,) = tmp_path.rglob("*.npz")
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "garbage":
        path.write_bytes(b"not a zip file")
    else:
        with np.load(path) as z:
            content = {k: z[k] for k in z.files}
        if damage == "payload":
            content["pos"] = content["pos"].copy()
            content["pos"][0] ^= 0xFF  # flip bits, keep the stored checksum
        else:
            meta = json.loads(str(content["meta"]))
            content = {"meta": np.array(json.dumps(meta)), "pos": content["pos"][:10], "neg": content["neg"][:10]}
        with open(path, "wb") as fh:
            np.savez(fh, **content)
    fresh = PerturbationBank(model, cache_root=tmp_path)
    with caplog.at_level(logging.WARNING, logger="advslam.attacks.bank"):
        d = fresh.perturbation(frames[1], "fgsm", 0.1)
    assert fresh.stats["corrupt"] == 1 and fresh.stats["gradients"] == 1
    assert "corrupt" in caplog.text and path.name in caplog.text
    assert np.array_equal(d, good)
    again = PerturbationBank(model, cache_root=tmp_path)
    again.perturbation(frames[1], "fgsm", 0.1)
    assert again.stats["gradients"] == 0 and again.stats["corrupt"] == 0


def test_interrupted_build_resumes(model, frames, tmp_path):
    def interrupted():
        for i, f in enumerate(frames):
            if i == 3:
                raise KeyboardInterrupt
            yield f

    bank = PerturbationBank(model, cache_root=tmp_path, batch_size=1)
    with pytest.raises(KeyboardInterrupt):
        bank.build(interrupted(), "fgsm", [0.1], progress=False)
    assert len(list(tmp_path.rglob("*.npz"))) == 3
    assert not list(tmp_path.rglob("*.tmp"))  # no half-written entries
    resumed = PerturbationBank(model, cache_root=tmp_path, batch_size=2).build(frames, "fgsm", [0.1],
                                                                               progress=False)
    assert resumed["hits"] == 3 and resumed["gradients"] == 2


def test_noise_through_the_bank_is_seeded_and_costs_nothing(model, frames, tmp_path):
    bank = PerturbationBank(model, cache_root=tmp_path)
    a = bank.perturbation(frames[0], "noise", 0.05, frame_index=4, seed=1, block=4)
    assert np.array_equal(a, bank.perturbation(frames[0], "noise", 0.05, frame_index=4, seed=1, block=4))
    assert not np.array_equal(a, bank.perturbation(frames[0], "noise", 0.05, frame_index=5, seed=1, block=4))
    assert bank.stats["gradients"] == 0 and not list(tmp_path.rglob("*.npz"))


def test_bank_accepts_tum_frames(model, xyz_head, tmp_path):
    from advslam.data.tum import TumSequence

    seq = TumSequence(xyz_head, max_frames=2)
    small = load_surrogate("random:mobilenetv2_050", resolution="resize")
    bank = PerturbationBank(small, cache_root=tmp_path, batch_size=2)
    stats = bank.build(seq, "fgsm", [0.05], progress=False)
    assert stats["frames"] == 2 and stats["gradients"] == 2
    d = bank.perturbation(seq[1].rgb, "fgsm", 0.05, frame_index=1)
    assert d.shape == (480, 640, 3) and bank.stats["hits"] == 1


@pytest.mark.parametrize("call,match", [
    (lambda b, f: b.perturbation(f, "fgsm", 0.0), "eps=0.0"),
    (lambda b, f: b.perturbation(f, "fgsm", 1.01), "eps=1.01"),
    (lambda b, f: b.perturbation(f, "pgd", 0.1, steps=0), "steps=0"),
    (lambda b, f: b.perturbation(f, "pgd", 0.1, alpha=-0.1), "alpha=-0.1"),
    (lambda b, f: b.perturbation(f, "deepfool", 0.1), "'deepfool'"),
    (lambda b, f: b.perturbation(f.astype(np.float32), "fgsm", 0.1), "float32"),
    (lambda b, f: b.build([f], "fgsm", [], progress=False), "empty"),
    (lambda b, f: b.perturbation(f, "noise", 0.1, blocks=4), "blocks"),
    (lambda b, f: b.perturbation(f, "pgd", 0.1, decay=1.0), "decay"),
    (lambda b, f: b.build([f], "fgsm", [0.1, 3.0], progress=False), "eps=3.0"),
])
def test_bad_bank_input(model, frames, tmp_path, call, match):
    bank = PerturbationBank(model, cache_root=tmp_path)
    with pytest.raises(AttackError, match=match):
        call(bank, frames[0])
    assert bank.stats["gradients"] == 0


def test_bad_bank_construction(model, tmp_path):
    with pytest.raises(AttackError, match="batch_size=0"):
        PerturbationBank(model, cache_root=tmp_path, batch_size=0)
    if not torch.cuda.is_available():
        with pytest.raises(AttackError, match="cuda"):
            PerturbationBank(model, cache_root=tmp_path, device="cuda")


def test_cli_builds_then_reuses(xyz_head, tmp_path, capsys):
    from advslam.cli import main

    argv = ["bank", "build", str(xyz_head), "--surrogate", "random:mobilenetv2_050", "--method", "fgsm",
            "--resolution", "resize", "--max-frames", "2", "--batch-size", "2", "--device", "cpu",
            "--cache", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["gradients"] == 2 and first["eps"] == list(STUDY_EPS)
    assert main(argv) == 0
    second = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert second["gradients"] == 0 and second["hits"] == 2
    assert main(argv[:3] + ["--surrogate", "magic:x", "--cache", str(tmp_path)]) == 2
    assert "'magic'" in capsys.readouterr().err
