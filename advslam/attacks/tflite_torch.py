"""Rebuild a quantized TFLite classifier as a float, differentiable torch module.

The study's surrogates are ImageNet classifiers the attacker knows. Offline, the real pretrained ones we have are
int8/uint8 TFLite flatbuffers (Coral's MobileNets), which the TFLite runtime can run but not differentiate. We
parse the flatbuffer with the ``tflite`` package, dequantize every constant tensor with its own scale and zero
point (per-tensor or per-channel) and replay the op list in float torch. Nothing in torch/onnx2torch reads
TFLite, so the op translation is written here; it is deliberately generic (driven by the op list and options),
not a hand-built MobileNet.

Layout: TFLite is NHWC; every rank-4 activation is kept NCHW here and converted only where an op's semantics
depend on the layout (RESHAPE, FULLY_CONNECTED's flattening).

Fidelity: activations are float (no re-quantization), so the graph is the dequantized network; the quantized
graph's fused activations are honoured, and optionally (``clamp_to_range=True``) every activation is clamped to
the float range its uint8 quantization can represent, as the integer kernels do.

A corrupt or truncated file (a flipped byte in the flatbuffer's tables) gives one AttackError naming it, from
reading or from one smoke forward at load time, never a raw struct/index error from deep in the reader.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from advslam.attacks.surrogate_base import Classifier, check_resolution
from advslam.errors import AttackError
from advslam.core.provenance import sha256_file

logger = logging.getLogger(__name__)


def _enum_names(enum_cls) -> dict[int, str]:
    return {v: k for k, v in vars(enum_cls).items() if not k.startswith("_") and isinstance(v, int)}


def _tflite():
    try:
        import tflite
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise AttackError("the 'tflite' package is needed to read TFLite models: pip install tflite") from exc
    return tflite


# -- flatbuffer reading --------------------------------------------------------------------------------------

_NP_DTYPES = {"UINT8": np.uint8, "INT8": np.int8, "INT32": np.int32, "INT64": np.int64, "FLOAT32": np.float32,
              "INT16": np.int16, "FLOAT16": np.float16}


class _Tensor:
    """One flatbuffer tensor: shape, type, quantization, constant data (dequantized) if it has a buffer."""

    def __init__(self, model, graph, index: int, tfl):
        t = graph.Tensors(index)
        self.index = index
        self.name = t.Name().decode(errors="replace")
        self.shape = tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()
        self.dtype = _enum_names(tfl.TensorType)[t.Type()]
        q = t.Quantization()
        self.scale = q.ScaleAsNumpy().astype(np.float32) if q is not None and q.ScaleLength() else None
        self.zero_point = q.ZeroPointAsNumpy().astype(np.int64) if q is not None and q.ZeroPointLength() else None
        self.qdim = int(q.QuantizedDimension()) if q is not None else 0
        buf = model.Buffers(t.Buffer())
        raw = buf.DataAsNumpy() if buf is not None and buf.DataLength() else None
        self.data: np.ndarray | None = None
        if raw is not None:
            if self.dtype not in _NP_DTYPES:
                raise AttackError(f"tensor {self.name!r}: constant of type {self.dtype} not supported")
            self.data = np.frombuffer(raw.tobytes(), dtype=_NP_DTYPES[self.dtype]).reshape(self.shape)

    def dequantized(self) -> np.ndarray:
        """Constant value as float32: ``scale * (q - zero_point)``, per channel along ``qdim`` when needed."""
        if self.data is None:
            raise AttackError(f"tensor {self.name!r} has no constant data")
        if self.dtype.startswith("FLOAT") or self.scale is None:
            return self.data.astype(np.float32)
        bshape = [1] * self.data.ndim
        if self.scale.size > 1:  # per-channel quantization
            bshape[self.qdim] = self.scale.size
        scale = self.scale.reshape(bshape)
        zp = (self.zero_point if self.zero_point is not None else np.zeros(1, np.int64)).reshape(
            bshape if self.zero_point is not None and self.zero_point.size > 1 else [1] * self.data.ndim)
        return (scale * (self.data.astype(np.int64) - zp).astype(np.float32)).astype(np.float32)

    def float_range(self) -> tuple[float, float] | None:
        """The float interval an integer activation tensor can represent, or None for float/unquantized."""
        if self.scale is None or self.scale.size != 1 or self.dtype not in ("UINT8", "INT8"):
            return None
        info = np.iinfo(_NP_DTYPES[self.dtype])
        zp = int(self.zero_point[0]) if self.zero_point is not None else 0
        s = float(self.scale[0])
        return s * (info.min - zp), s * (info.max - zp)


def _same_pad(size: int, k: int, s: int, d: int) -> tuple[int, int]:
    # TF "SAME": output = ceil(size / stride); the extra pad goes after (bottom/right), unlike torch's symmetric.
    total = max((-(-size // s) - 1) * s + (k - 1) * d + 1 - size, 0)
    return total // 2, total - total // 2


def _pad_nchw(x: torch.Tensor, padding: str, kh: int, kw: int, sh: int, sw: int, dh: int = 1,
              dw: int = 1, value: float = 0.0) -> torch.Tensor:
    if padding == "VALID":
        return x
    top, bottom = _same_pad(x.shape[-2], kh, sh, dh)
    left, right = _same_pad(x.shape[-1], kw, sw, dw)
    if top == bottom == left == right == 0:
        return x
    return F.pad(x, (left, right, top, bottom), value=value)


_ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "NONE": lambda x: x,
    "RELU": F.relu,
    "RELU6": F.relu6,
    "RELU_N1_TO_1": lambda x: x.clamp(-1.0, 1.0),
    "TANH": torch.tanh,
}


class _Op(nn.Module):
    """One TFLite operator: reads activations by tensor index, writes its outputs by tensor index."""

    def __init__(self, name: str, inputs: list[int], outputs: list[int]):
        super().__init__()
        self.op_name, self.inputs, self.outputs = name, inputs, outputs

    def extra_repr(self) -> str:
        return f"{self.op_name} {self.inputs} -> {self.outputs}"


#: Larger input sides than this are read as a corrupt shape field (the smoke forward would not fit in memory).
_MAX_INPUT_SIDE = 4096
_CORRUPT_HINT = "the file is corrupt or truncated: download it again (or pass another .tflite classifier)"


@contextmanager
def _corruption_as_attack_error(path: Path):
    """One AttackError naming ``path`` for whatever reading or replaying the graph raises. A flipped byte in
    the flatbuffer's tables surfaces as struct, index, key, value or torch shape errors, wherever the bad
    offset is first followed; the package's own errors gain the file name."""
    try:
        yield
    except AttackError as exc:
        if str(path) in str(exc):
            raise
        raise AttackError(f"{path}: {exc}") from exc
    except Exception as exc:
        kind = type(exc).__qualname__ if type(exc).__module__ == "builtins" else \
            f"{type(exc).__module__}.{type(exc).__qualname__}"
        raise AttackError(f"{path} is not a readable TFLite model ({kind}: {exc}); " + _CORRUPT_HINT) from exc


class TFLiteGraph(nn.Module):
    """A float torch replay of a TFLite subgraph. ``forward(x_nchw)`` returns the graph output (NCHW kept for
    rank 4), or the pre-softmax logits when ``logits=True`` and the output comes from a final SOFTMAX."""

    def __init__(self, path: str | Path, global_pool: bool = False, logits: bool = True,
                 clamp_to_range: bool = False):
        super().__init__()
        path = Path(path)
        if not path.is_file():
            raise AttackError(f"TFLite model {path} not found; pass the path of a .tflite classifier "
                              "(e.g. <shared>/models/imagenet/mobilenet_v2_1.0_224_quant.tflite)")
        tfl = _tflite()
        buf = path.read_bytes()
        if not tfl.Model.ModelBufferHasIdentifier(buf, 0):  # the TFLite runtime's verifier checks it too
            raise AttackError(f"{path} is not a TFLite model (no 'TFL3' file identifier at byte 4); "
                              + _CORRUPT_HINT)
        self.path = path
        self.global_pool, self.clamp_to_range = global_pool, clamp_to_range
        with _corruption_as_attack_error(path):
            self._build(tfl.Model.GetRootAsModel(buf, 0), tfl, logits)
        logger.debug("loaded %s: %d ops, input %s", path, len(self.ops), self.input_shape_nhwc)

    def _build(self, model, tfl, logits: bool) -> None:
        if model.SubgraphsLength() != 1:
            raise AttackError(f"{model.SubgraphsLength()} subgraphs; only single-graph models are supported")
        graph = model.Subgraphs(0)
        op_names = _enum_names(tfl.BuiltinOperator)
        self.tensors = {i: _Tensor(model, graph, i, tfl) for i in range(graph.TensorsLength())}
        self.input_index = int(graph.InputsAsNumpy()[0])
        self.output_index = int(graph.OutputsAsNumpy()[0])
        ops: list[_Op] = []
        for i in range(graph.OperatorsLength()):
            op = graph.Operators(i)
            code = model.OperatorCodes(op.OpcodeIndex())
            # Schema v3a moved codes >127 to BuiltinCode; older files keep them in DeprecatedBuiltinCode.
            name = op_names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "UNKNOWN")
            if name == "CUSTOM":
                name = f"CUSTOM:{code.CustomCode().decode(errors='replace')}"
            builder = _BUILDERS.get(name)
            if builder is None:
                raise AttackError(f"operator #{i} {name} is not supported by the TFLite->torch converter "
                                  f"(supported: {', '.join(sorted(_BUILDERS))})")
            ins = [int(j) for j in op.InputsAsNumpy()] if op.InputsLength() else []
            outs = [int(j) for j in op.OutputsAsNumpy()]
            ops.append(builder(self, name, op, ins, outs, tfl))
        self.ops = nn.ModuleList(ops)
        self.result_index = self.output_index
        last = ops[-1] if ops else None
        if logits and last is not None and last.op_name == "SOFTMAX" and last.outputs == [self.output_index]:
            self.result_index = last.inputs[0]
            self.ops = nn.ModuleList(ops[:-1])
        inp = self.tensors[self.input_index]
        self.input_shape_nhwc = inp.shape
        self.input_quant = (float(inp.scale[0]), int(inp.zero_point[0])) if inp.scale is not None else None

    # helpers for the op builders
    def const(self, index: int) -> torch.Tensor:
        return torch.from_numpy(self.tensors[index].dequantized().copy())

    def finish(self, x: torch.Tensor, out_index: int) -> torch.Tensor:
        if self.clamp_to_range:
            rng = self.tensors[out_index].float_range()
            if rng is not None:
                x = x.clamp(*rng)
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values: dict[int, torch.Tensor] = {self.input_index: x}
        for op in self.ops:
            outs = op(values)
            for idx, val in zip(op.outputs, outs):
                values[idx] = self.finish(val, idx)
        return values[self.result_index]


# -- op builders ---------------------------------------------------------------------------------------------

def _options(op, cls):
    opts = op.BuiltinOptions()
    if opts is None:
        return None
    o = cls()
    o.Init(opts.Bytes, opts.Pos)
    return o


def _padding_name(tfl, code: int) -> str:
    return _enum_names(tfl.Padding)[code]


def _activation(tfl, code: int, where: str) -> Callable:
    name = _enum_names(tfl.ActivationFunctionType)[code]
    if name not in _ACTIVATIONS:
        raise AttackError(f"{where}: fused activation {name} is not supported")
    return _ACTIVATIONS[name]


class _Conv(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        depthwise = name == "DEPTHWISE_CONV_2D"
        o = _options(op, tfl.DepthwiseConv2DOptions if depthwise else tfl.Conv2DOptions)
        w = graph.const(ins[1])  # CONV: [out, kh, kw, in]; DEPTHWISE: [1, kh, kw, in * multiplier]
        if depthwise:
            self.groups = graph.tensors[ins[0]].shape[-1]
            w = w.permute(3, 0, 1, 2)  # -> [in * mult, 1, kh, kw]
        else:
            self.groups = 1
            w = w.permute(0, 3, 1, 2)  # -> [out, in, kh, kw]
        self.weight = nn.Parameter(w.contiguous(), requires_grad=False)
        has_bias = len(ins) > 2 and ins[2] >= 0
        self.bias = nn.Parameter(graph.const(ins[2]), requires_grad=False) if has_bias else None
        self.stride = (o.StrideH(), o.StrideW())
        self.dilation = (o.DilationHFactor(), o.DilationWFactor())
        self.padding = _padding_name(tfl, o.Padding())
        self.act = _activation(tfl, o.FusedActivationFunction(), name)

    def forward(self, values):
        x = values[self.inputs[0]]
        kh, kw = self.weight.shape[-2:]
        x = _pad_nchw(x, self.padding, kh, kw, *self.stride, *self.dilation)
        y = F.conv2d(x, self.weight, self.bias, stride=self.stride, dilation=self.dilation, groups=self.groups)
        return [self.act(y)]


class _Pool(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        o = _options(op, tfl.Pool2DOptions)
        self.kernel = (o.FilterHeight(), o.FilterWidth())
        self.stride = (o.StrideH(), o.StrideW())
        self.padding = _padding_name(tfl, o.Padding())
        self.act = _activation(tfl, o.FusedActivationFunction(), name)
        in_hw = graph.tensors[ins[0]].shape[1:3]
        # A pool whose window covers the whole nominal feature map is the classifier's global pool; at another
        # input size ("native") it must stay global, or the head sees a spatial map.
        self.make_global = graph.global_pool and name == "AVERAGE_POOL_2D" and tuple(in_hw) == self.kernel

    def forward(self, values):
        x = values[self.inputs[0]]
        if self.make_global:
            return [self.act(x.mean(dim=(-2, -1), keepdim=True))]
        if self.op_name == "MAX_POOL_2D":
            x = _pad_nchw(x, self.padding, *self.kernel, *self.stride, value=float("-inf"))
            return [self.act(F.max_pool2d(x, self.kernel, self.stride))]
        # TF's SAME average pool divides by the number of *valid* cells, so pad and count separately.
        if self.padding == "SAME":
            ones = torch.ones_like(x[:1, :1])
            xs = F.avg_pool2d(_pad_nchw(x, "SAME", *self.kernel, *self.stride), self.kernel, self.stride)
            cnt = F.avg_pool2d(_pad_nchw(ones, "SAME", *self.kernel, *self.stride), self.kernel, self.stride)
            return [self.act(xs / cnt)]
        return [self.act(F.avg_pool2d(x, self.kernel, self.stride))]


def _to_nhwc(x: torch.Tensor) -> torch.Tensor:
    return x.permute(0, 2, 3, 1) if x.ndim == 4 else x


def _to_nchw(x: torch.Tensor) -> torch.Tensor:
    return x.permute(0, 3, 1, 2) if x.ndim == 4 else x


class _Reshape(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        out_shape = graph.tensors[outs[0]].shape
        if not out_shape:
            o = _options(op, tfl.ReshapeOptions)
            out_shape = tuple(int(s) for s in o.NewShapeAsNumpy()) if o is not None else ()
        if not out_shape and len(ins) > 1 and graph.tensors[ins[1]].data is not None:
            out_shape = tuple(int(s) for s in graph.tensors[ins[1]].data)
        if not out_shape:
            raise AttackError(f"RESHAPE -> tensor {graph.tensors[outs[0]].name!r}: target shape unknown")
        # Batch stays free; the rest is the file's static shape, so a wrong spatial size surfaces as a wrong
        # logits shape instead of being silently absorbed.
        self.shape = (-1, *out_shape[1:])

    def forward(self, values):
        x = _to_nhwc(values[self.inputs[0]])
        return [_to_nchw(x.reshape(self.shape))]


class _Add(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        o = _options(op, tfl.AddOptions if name == "ADD" else tfl.MulOptions)
        self.act = _activation(tfl, o.FusedActivationFunction() if o is not None else 0, name)
        self.consts = nn.ParameterDict()
        for k, idx in enumerate(ins):
            if graph.tensors[idx].data is not None:
                c = graph.const(idx)
                self.consts[str(k)] = nn.Parameter(_to_nchw(c) if c.ndim == 4 else c, requires_grad=False)

    def forward(self, values):
        a, b = (self.consts[str(k)] if str(k) in self.consts else values[i] for k, i in enumerate(self.inputs))
        return [self.act(a + b if self.op_name == "ADD" else a * b)]


class _FullyConnected(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        o = _options(op, tfl.FullyConnectedOptions)
        self.weight = nn.Parameter(graph.const(ins[1]), requires_grad=False)  # [out, in], like torch
        has_bias = len(ins) > 2 and ins[2] >= 0
        self.bias = nn.Parameter(graph.const(ins[2]), requires_grad=False) if has_bias else None
        self.act = _activation(tfl, o.FusedActivationFunction() if o is not None else 0, name)

    def forward(self, values):
        x = _to_nhwc(values[self.inputs[0]]).reshape(-1, self.weight.shape[1])
        return [self.act(F.linear(x, self.weight, self.bias))]


class _Softmax(_Op):
    def __init__(self, graph: TFLiteGraph, name, op, ins, outs, tfl):
        super().__init__(name, ins, outs)
        o = _options(op, tfl.SoftmaxOptions)
        self.beta = float(o.Beta()) if o is not None else 1.0

    def forward(self, values):
        return [torch.softmax(self.beta * values[self.inputs[0]], dim=-1)]


class _Identity(_Op):
    """QUANTIZE / DEQUANTIZE: a no-op in the float replay."""

    def forward(self, values):
        return [values[self.inputs[0]]]


def _identity(graph, name, op, ins, outs, tfl):
    return _Identity(name, ins, outs)


_BUILDERS: dict[str, Callable[..., _Op]] = {
    "CONV_2D": _Conv,
    "DEPTHWISE_CONV_2D": _Conv,
    "AVERAGE_POOL_2D": _Pool,
    "MAX_POOL_2D": _Pool,
    "ADD": _Add,
    "MUL": _Add,
    "RESHAPE": _Reshape,
    "FULLY_CONNECTED": _FullyConnected,
    "SOFTMAX": _Softmax,
    "QUANTIZE": _identity,
    "DEQUANTIZE": _identity,
}


# -- public API ----------------------------------------------------------------------------------------------

def imagenet_labels(path: str | Path) -> list[str]:
    """Class names, one per line (Coral's 1001-class list: index 0 is ``background``)."""
    path = Path(path)
    if not path.is_file():
        raise AttackError(f"label file {path} not found; it ships beside the model as imagenet_labels.txt")
    labels = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        # Accept both "name" and "<index> name" layouts.
        head, _, rest = line.partition(" ")
        labels.append(rest.strip() if head.isdigit() and rest else line)
    return labels


@lru_cache(maxsize=8)
def _sha(path: str, mtime: float) -> str:
    return sha256_file(Path(path))


def tflite_classifier(path: str | Path, resolution: str = "native", clamp_to_range: bool = False) -> Classifier:
    """A :class:`~advslam.attacks.surrogate_base.Classifier` rebuilt from a quantized TFLite ImageNet classifier.

    Input RGB in [0, 1] is mapped to the float value of the model's uint8 input quantization
    (``scale * (255 x - zero_point)``), so the module's own normalization is inside; the output is the
    pre-softmax logits (N, classes). ``native`` makes the final fixed-window average pool global so any frame
    size works; ``resize`` keeps the file's graph and bilinearly resizes to its input size.
    """
    check_resolution(resolution)
    path = Path(path).expanduser()
    net = TFLiteGraph(path, global_pool=resolution == "native", logits=True, clamp_to_range=clamp_to_range)
    with _corruption_as_attack_error(path):
        n, h, w, c = net.input_shape_nhwc
        if c != 3:
            raise AttackError(f"input has {c} channels, expected RGB (3)")
        if not (0 < h <= _MAX_INPUT_SIDE and 0 < w <= _MAX_INPUT_SIDE):
            raise AttackError(f"input size {h}x{w} is not an image size; " + _CORRUPT_HINT)
        if net.input_quant is None:
            mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)  # a float model: assume it takes [0, 1]
        else:
            scale, zp = net.input_quant
            # x_float = scale * (255 x - zp) = (x - zp / 255) / (1 / (255 scale))
            mean, std = (zp / 255.0,) * 3, (1.0 / (255.0 * scale),) * 3
        out_shape = net.tensors[net.result_index].shape
        num_classes = int(out_shape[-1])
        # The file name, not its location: the sha256 weights_id already pins the content, and caches stay
        # valid when the shared directory moves.
        spec = f"tflite:{path.name}"
        sur = Classifier(net, spec=spec, weights_id=_sha(str(path.resolve()), path.stat().st_mtime), mean=mean,
                         std=std, input_size=(h, w), num_classes=num_classes, resolution=resolution)
        # One forward at the file's own input size: a corrupt shape or stride fails here, naming the file,
        # rather than inside the first attack.
        with torch.no_grad():
            sur(torch.zeros(1, 3, h, w))
    labels_path = path.parent / "imagenet_labels.txt"
    sur.labels = imagenet_labels(labels_path) if labels_path.is_file() else None
    return sur
