"""TFLite -> torch converter: agreement with the TFLite runtime on real TUM frames, native shapes, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from advslam.attacks import tflite_torch
from advslam.attacks.surrogates import load_surrogate
from advslam.attacks.tflite_torch import imagenet_labels, tflite_classifier
from advslam.data.tum import TumSequence
from advslam.errors import AttackError

MODELS = {"v2": "models/imagenet/mobilenet_v2_1.0_224_quant.tflite",
          "v1": "models/imagenet/mobilenet_v1_0.75_192_quant.tflite"}


def _frames(root, n: int) -> torch.Tensor:
    seq = TumSequence(root, max_frames=n)
    return torch.stack([torch.from_numpy(f.rgb).permute(2, 0, 1) for f in seq]).float() / 255.0


@pytest.fixture(scope="module")
def frames50(xyz_head) -> torch.Tensor:
    return _frames(xyz_head, 50)


@pytest.mark.parametrize("which", ["v2", "v1"])
def test_top1_agrees_with_tflite_runtime(shared, frames50, which):
    from ai_edge_litert.interpreter import Interpreter

    path = shared(MODELS[which])
    sur = tflite_classifier(path, resolution="resize")
    # The runtime takes uint8 at the model's input size: resize once, quantize, feed both the same pixels.
    small = F.interpolate(frames50, size=sur.input_size, mode="bilinear", align_corners=False)
    q = (small * 255).round().clamp(0, 255).to(torch.uint8)
    it = Interpreter(model_path=str(path))
    it.allocate_tensors()
    inp, out = it.get_input_details()[0], it.get_output_details()[0]
    rt = []
    for img in q.permute(0, 2, 3, 1).numpy():
        it.set_tensor(inp["index"], img[None])
        it.invoke()
        scale, zp = out["quantization"]
        rt.append((it.get_tensor(out["index"])[0].astype(np.float32) - zp) * scale)
    rt = np.stack(rt)
    with torch.no_grad():
        probs = torch.softmax(sur(q.float() / 255.0), dim=1).numpy()
    agreement = float((probs.argmax(1) == rt.argmax(1)).mean())
    assert agreement >= 0.9, f"{which}: top-1 agreement {agreement:.2f}"
    # The runtime's uint8 softmax ties near-equal classes (its argmax then takes the lower index): counting a
    # torch top-1 that is among the runtime's tied maxima, the two must agree on every frame but a rare one.
    top = probs.argmax(1)
    tie_aware = float((rt[np.arange(len(top)), top] == rt.max(1)).mean())
    assert tie_aware >= 0.98, f"{which}: tie-aware top-1 agreement {tie_aware:.2f}"
    # The runtime's softmax is uint8 with step 1/256: the float replay must sit well inside that step.
    assert np.abs(probs - rt).mean() < 1e-3


@pytest.mark.parametrize("which", ["v2", "v1"])
def test_native_full_frame_logits_and_gradients(shared, xyz_head, which):
    sur = load_surrogate(f"tflite:{shared(MODELS[which])}", resolution="native")
    assert sur.num_classes == 1001 and sur.weights_id and sur.spec.startswith("tflite:")
    x = _frames(xyz_head, 1).requires_grad_(True)
    assert x.shape[-2:] == (480, 640)
    logits = sur(x)
    assert logits.shape == (1, 1001)
    ctx = sur.prepare(x.detach())
    sur.loss(x, ctx).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_resize_full_frame_differentiable(shared, xyz_head):
    sur = tflite_classifier(shared(MODELS["v1"]), resolution="resize")
    x = _frames(xyz_head, 1).requires_grad_(True)
    sur(x).max().backward()
    assert sur(x.detach()).shape == (1, 1001)
    assert x.grad.shape == x.shape and x.grad.abs().sum() > 0


def test_naive_full_frame_is_caught(shared, xyz_head):
    """Without the global pool, the fixed 7x7 pool leaves a spatial map: the Classifier must refuse it."""
    sur = tflite_classifier(shared(MODELS["v2"]), resolution="resize")
    sur.resolution = "native"  # bypass the resize: feed 640x480 to the file's own graph
    with pytest.raises(AttackError, match="expected \\(1, 1001\\)"):
        sur(_frames(xyz_head, 1))


def test_weights_id_is_file_sha256(shared):
    from advslam.core.provenance import sha256_file

    path = shared(MODELS["v1"])
    a, b = tflite_classifier(path, "native"), tflite_classifier(path, "resize")
    assert a.weights_id == b.weights_id == sha256_file(path)
    assert a.cache_key() != b.cache_key()


def test_labels(shared):
    labels = imagenet_labels(shared("models/imagenet/imagenet_labels.txt"))
    assert len(labels) == 1001 and labels[0].lower() == "background"


def test_unknown_op_names_it(shared, monkeypatch):
    monkeypatch.delitem(tflite_torch._BUILDERS, "DEPTHWISE_CONV_2D")
    with pytest.raises(AttackError, match="DEPTHWISE_CONV_2D"):
        tflite_classifier(shared(MODELS["v1"]))


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(AttackError, match="not found"):
        load_surrogate(f"tflite:{tmp_path / 'nope.tflite'}")
    bad = tmp_path / "bad.tflite"
    bad.write_bytes(b"\x00" * 7)
    with pytest.raises(AttackError, match="bad.tflite"):
        tflite_classifier(bad)


def test_same_padding_is_tf_asymmetric():
    # 224 -> stride 2, k 3: TF pads 0 before, 1 after (torch's symmetric padding=1 would shift the grid).
    assert tflite_torch._same_pad(224, 3, 2, 1) == (0, 1)
    assert tflite_torch._same_pad(225, 3, 2, 1) == (1, 1)
    assert tflite_torch._same_pad(7, 1, 1, 1) == (0, 0)


def _table_fields(buf: bytes) -> list[int]:
    """Byte offsets of the flatbuffer fields that locate the model's parts: the root offset, the file
    identifier, and the model's and its subgraph's vector offsets (operator codes, subgraphs, buffers, tensors,
    inputs, outputs, operators)."""
    import tflite

    model = tflite.Model.GetRootAsModel(buf, 0)
    graph = model.Subgraphs(0)
    fields = [0, 4]
    for table, slots in ((model._tab, (6, 8, 12)), (graph._tab, (4, 6, 8, 10))):
        fields += [table.Pos + table.Offset(slot) for slot in slots if table.Offset(slot)]
    return fields


@pytest.mark.parametrize("which", ["v2", "v1"])
def test_flipped_bytes_give_one_attack_error_naming_the_file(shared, tmp_path, which):
    good = shared(MODELS[which]).read_bytes()
    offsets = _table_fields(good)
    assert len(set(offsets)) == len(offsets) > 2  # every field is present in Coral's files
    for off in offsets:
        bad = bytearray(good)
        bad[off:off + 4] = bytes(b ^ 0xFF for b in bad[off:off + 4])
        path = tmp_path / f"flipped_at_{off}.tflite"
        path.write_bytes(bytes(bad))
        with pytest.raises(AttackError, match=path.name):  # not struct.error & co. from the flatbuffer reader
            load_surrogate(f"tflite:{path}")
    truncated = tmp_path / "truncated.tflite"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(AttackError, match="truncated.tflite"):
        load_surrogate(f"tflite:{truncated}")


def test_known_models_table_pins_the_shared_files(shared):
    from advslam.attacks.imagenet_models import IMAGENET_MODELS
    from advslam.core.provenance import sha256_file

    assert {m.relpath for m in IMAGENET_MODELS.values()} == set(MODELS.values())
    for model in IMAGENET_MODELS.values():
        assert sha256_file(shared(model.relpath)) == model.sha256, model.relpath


@pytest.mark.parametrize("which", ["v2", "v1"])
def test_known_model_by_name_is_the_shared_file(shared, which):
    from advslam.attacks.imagenet_models import IMAGENET_MODELS

    path = shared(MODELS[which])
    by_name = load_surrogate(f"tflite:{path.stem}", resolution="resize")
    by_path = load_surrogate(f"tflite:{path}", resolution="resize")
    assert by_name.weights_id == by_path.weights_id == IMAGENET_MODELS[path.stem].sha256
    assert by_name.cache_key() == by_path.cache_key()


def test_default_surrogate_is_the_shared_mobilenet_v2(shared):
    from advslam.attacks.surrogates import default_surrogate

    assert default_surrogate() == f"tflite:{shared(MODELS['v2'])}"
