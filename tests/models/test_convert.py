"""The TFLite-to-ONNX converter, operator by operator, against LiteRT's reference kernels.

Each case is a one-operator TFLite model built here with the flatbuffer builder of the ``tflite``
package, with options the three BlazePose models do not all use (odd sizes with SAME padding,
depth multipliers, non-global pools, other resize modes, constant broadcasting).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import flatbuffers
import numpy as np
import onnxruntime as ort
import pytest
import tflite
from helpers import skip_or_fail

from torchcap.models import ModelConversionError
from torchcap.models.convert import convert_tflite

OP_TOL = 1e-5  # float32, one operator, values of order 1

_F32, _F16, _I32 = 0, 1, 2
_NP = {_F32: np.float32, _F16: np.float16, _I32: np.int32}


def _mod(name: str):
    return sys.modules[f"tflite.{name}"]


@dataclass
class Graph:
    """A one-subgraph TFLite model under construction."""

    tensors: list[tuple[str, tuple[int, ...], int, np.ndarray | None]] = field(default_factory=list)
    ops: list[tuple[int, list[int], list[int], str | None, dict]] = field(default_factory=list)
    custom: dict[int, tuple[str, bytes]] = field(default_factory=dict)  # op index -> code, options
    inputs: list[int] = field(default_factory=list)
    outputs: list[int] = field(default_factory=list)

    def tensor(self, shape, dtype=_F32, data=None, name=None) -> int:
        arr = None if data is None else np.asarray(data, dtype=_NP[dtype]).reshape(shape)
        self.tensors.append((name or f"t{len(self.tensors)}", tuple(shape), dtype, arr))
        return len(self.tensors) - 1

    def op(self, code: int, inputs, outputs, options: str | None = None, **fields) -> None:
        self.ops.append((code, list(inputs), list(outputs), options, fields))

    def custom_op(self, code: str, inputs, outputs, options: bytes) -> None:
        self.custom[len(self.ops)] = (code, options)
        self.op(B.CUSTOM, inputs, outputs)

    def build(self) -> bytes:
        b = flatbuffers.Builder(1024)
        # buffers: 0 is the empty sentinel, then one per constant
        buf_offsets, buf_index = [], []
        _mod("Buffer").BufferStart(b)
        buf_offsets.append(_mod("Buffer").BufferEnd(b))
        for _, _, _, data in self.tensors:
            if data is None:
                buf_index.append(0)
                continue
            # a 16-byte aligned byte vector, as TFLite writers make them
            payload = data.tobytes()
            b.StartVector(1, len(payload), 16)
            b.head -= len(payload)
            b.Bytes[b.head : b.head + len(payload)] = payload
            vec = b.EndVector()
            _mod("Buffer").BufferStart(b)
            _mod("Buffer").BufferAddData(b, vec)
            buf_index.append(len(buf_offsets))
            buf_offsets.append(_mod("Buffer").BufferEnd(b))
        tensor_offsets = []
        for (name, shape, dtype, _), bi in zip(self.tensors, buf_index, strict=True):
            name_off = b.CreateString(name)
            shape_off = b.CreateNumpyVector(np.array(shape, np.int32))
            t = _mod("Tensor")
            t.TensorStart(b)
            t.TensorAddShape(b, shape_off)
            t.TensorAddType(b, dtype)
            t.TensorAddBuffer(b, bi)
            t.TensorAddName(b, name_off)
            tensor_offsets.append(t.TensorEnd(b))
        keys = [(c, self.custom.get(i, ("", b""))[0]) for i, (c, *_) in enumerate(self.ops)]
        codes = sorted(set(keys))
        op_offsets = []
        for i, (_, ins, outs, opt_name, fields) in enumerate(self.ops):
            opt_off = None
            custom_off = None
            if i in self.custom:
                custom_off = b.CreateNumpyVector(np.frombuffer(self.custom[i][1], np.uint8))
            if opt_name is not None:
                m = _mod(opt_name)
                getattr(m, f"{opt_name}Start")(b)
                for key, value in fields.items():
                    getattr(m, f"{opt_name}Add{key}")(b, value)
                opt_off = getattr(m, f"{opt_name}End")(b)
            ins_off = b.CreateNumpyVector(np.array(ins, np.int32))
            outs_off = b.CreateNumpyVector(np.array(outs, np.int32))
            o = _mod("Operator")
            o.OperatorStart(b)
            o.OperatorAddOpcodeIndex(b, codes.index(keys[i]))
            if custom_off is not None:
                o.OperatorAddCustomOptions(b, custom_off)
            o.OperatorAddInputs(b, ins_off)
            o.OperatorAddOutputs(b, outs_off)
            if opt_off is not None:
                o.OperatorAddBuiltinOptionsType(b, getattr(tflite.BuiltinOptions, opt_name))
                o.OperatorAddBuiltinOptions(b, opt_off)
            op_offsets.append(o.OperatorEnd(b))
        code_offsets = []
        for code, custom_name in codes:
            oc = _mod("OperatorCode")
            name_off = b.CreateString(custom_name) if custom_name else None
            oc.OperatorCodeStart(b)
            if name_off is not None:
                oc.OperatorCodeAddCustomCode(b, name_off)
            oc.OperatorCodeAddDeprecatedBuiltinCode(b, min(code, 127))
            oc.OperatorCodeAddBuiltinCode(b, code)
            oc.OperatorCodeAddVersion(b, 1)
            code_offsets.append(oc.OperatorCodeEnd(b))

        def vector(start, offsets):
            start(b, len(offsets))
            for off in reversed(offsets):
                b.PrependUOffsetTRelative(off)
            return b.EndVector()

        sg = _mod("SubGraph")
        t_vec = vector(sg.SubGraphStartTensorsVector, tensor_offsets)
        o_vec = vector(sg.SubGraphStartOperatorsVector, op_offsets)
        in_vec = b.CreateNumpyVector(np.array(self.inputs, np.int32))
        out_vec = b.CreateNumpyVector(np.array(self.outputs, np.int32))
        sg.SubGraphStart(b)
        sg.SubGraphAddTensors(b, t_vec)
        sg.SubGraphAddInputs(b, in_vec)
        sg.SubGraphAddOutputs(b, out_vec)
        sg.SubGraphAddOperators(b, o_vec)
        sub = sg.SubGraphEnd(b)
        m = _mod("Model")
        codes_vec = vector(m.ModelStartOperatorCodesVector, code_offsets)
        subs_vec = vector(m.ModelStartSubgraphsVector, [sub])
        bufs_vec = vector(m.ModelStartBuffersVector, buf_offsets)
        m.ModelStart(b)
        m.ModelAddVersion(b, 3)
        m.ModelAddOperatorCodes(b, codes_vec)
        m.ModelAddSubgraphs(b, subs_vec)
        m.ModelAddBuffers(b, bufs_vec)
        b.Finish(m.ModelEnd(b), file_identifier=b"TFL3")
        return bytes(b.Output())


def _litert(model: bytes, x: np.ndarray, *, xnnpack: bool = False) -> list[np.ndarray]:
    try:
        from ai_edge_litert.interpreter import Interpreter, OpResolverType
    except ImportError:
        skip_or_fail("ai-edge-litert is not installed (pip install -e '.[dev]')")
    resolver = OpResolverType.AUTO if xnnpack else OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES
    it = Interpreter(model_content=model, experimental_op_resolver_type=resolver)
    it.allocate_tensors()
    it.set_tensor(it.get_input_details()[0]["index"], x)
    it.invoke()
    return [it.get_tensor(o["index"]) for o in it.get_output_details()]


def _onnx(model: bytes, x: np.ndarray) -> list[np.ndarray]:
    proto = convert_tflite(model, name="case")
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    feed = x.transpose(0, 3, 1, 2) if x.ndim == 4 else x
    return sess.run(None, {sess.get_inputs()[0].name: feed})


B = tflite.BuiltinOperator
SAME, VALID = 0, 1
RELU, RELU6 = 1, 3


def _rand(rng, *shape):
    return rng.standard_normal(shape).astype(np.float32)


def case_conv_same_stride2_relu6(rng):
    g = Graph()
    x = g.tensor((1, 7, 9, 3))
    w = g.tensor((4, 3, 3, 3), data=_rand(rng, 4, 3, 3, 3))
    bias = g.tensor((4,), data=_rand(rng, 4))
    y = g.tensor((1, 4, 5, 4))
    g.op(
        B.CONV_2D,
        [x, w, bias],
        [y],
        "Conv2DOptions",
        Padding=SAME,
        StrideH=2,
        StrideW=2,
        DilationHFactor=1,
        DilationWFactor=1,
        FusedActivationFunction=RELU6,
    )
    return g, (1, 7, 9, 3)


def case_conv_dilated_valid_fp16_weights(rng):
    g = Graph()
    x = g.tensor((1, 9, 9, 2))
    w16 = g.tensor((3, 3, 3, 2), dtype=_F16, data=_rand(rng, 3, 3, 3, 2))
    w = g.tensor((3, 3, 3, 2))
    b16 = g.tensor((3,), dtype=_F16, data=_rand(rng, 3))
    bias = g.tensor((3,))
    y = g.tensor((1, 5, 5, 3))
    g.op(B.DEQUANTIZE, [w16], [w])
    g.op(B.DEQUANTIZE, [b16], [bias])
    g.op(
        B.CONV_2D,
        [x, w, bias],
        [y],
        "Conv2DOptions",
        Padding=VALID,
        StrideH=1,
        StrideW=1,
        DilationHFactor=2,
        DilationWFactor=2,
        FusedActivationFunction=RELU,
    )
    return g, (1, 9, 9, 2)


def case_depthwise_multiplier2(rng):
    g = Graph()
    x = g.tensor((1, 8, 7, 3))
    w = g.tensor((1, 3, 3, 6), data=_rand(rng, 1, 3, 3, 6))
    bias = g.tensor((6,), data=_rand(rng, 6))
    y = g.tensor((1, 4, 4, 6))
    g.op(
        B.DEPTHWISE_CONV_2D,
        [x, w, bias],
        [y],
        "DepthwiseConv2DOptions",
        Padding=SAME,
        StrideH=2,
        StrideW=2,
        DepthMultiplier=2,
        DilationHFactor=1,
        DilationWFactor=1,
    )
    return g, (1, 8, 7, 3)


def case_average_pool_same(rng):
    g = Graph()
    x = g.tensor((1, 7, 8, 2))
    y = g.tensor((1, 4, 4, 2))
    g.op(
        B.AVERAGE_POOL_2D,
        [x],
        [y],
        "Pool2DOptions",
        Padding=SAME,
        StrideH=2,
        StrideW=2,
        FilterHeight=3,
        FilterWidth=3,
    )
    return g, (1, 7, 8, 2)


def case_max_pool_same(rng):
    g = Graph()
    x = g.tensor((1, 5, 5, 3))
    y = g.tensor((1, 3, 3, 3))
    g.op(
        B.MAX_POOL_2D,
        [x],
        [y],
        "Pool2DOptions",
        Padding=SAME,
        StrideH=2,
        StrideW=2,
        FilterHeight=2,
        FilterWidth=2,
    )
    return g, (1, 5, 5, 3)


def _resize(align: bool, half: bool, out=(8, 10)):
    def case(rng):
        g = Graph()
        x = g.tensor((1, 5, 4, 2))
        size = g.tensor((2,), dtype=_I32, data=np.array(out))
        y = g.tensor((1, *out, 2))
        g.op(
            B.RESIZE_BILINEAR,
            [x, size],
            [y],
            "ResizeBilinearOptions",
            AlignCorners=align,
            HalfPixelCenters=half,
        )
        return g, (1, 5, 4, 2)

    return case


def case_add_broadcast_constant_relu(rng):
    g = Graph()
    x = g.tensor((1, 4, 5, 3))
    c = g.tensor((3,), data=_rand(rng, 3))
    y = g.tensor((1, 4, 5, 3))
    g.op(B.ADD, [x, c], [y], "AddOptions", FusedActivationFunction=RELU)
    return g, (1, 4, 5, 3)


def case_mul_broadcast_rank4_constant(rng):
    g = Graph()
    x = g.tensor((1, 4, 5, 3))
    c = g.tensor((1, 1, 5, 1), data=_rand(rng, 1, 1, 5, 1))
    y = g.tensor((1, 4, 5, 3))
    g.op(B.MUL, [x, c], [y], "MulOptions")
    return g, (1, 4, 5, 3)


def case_concat_channels_then_reshape(rng):
    g = Graph()
    x = g.tensor((1, 3, 4, 2))
    c = g.tensor((1, 3, 4, 1), data=_rand(rng, 1, 3, 4, 1))
    cat = g.tensor((1, 3, 4, 3))
    shape = g.tensor((2,), dtype=_I32, data=np.array([-1, 36]))
    y = g.tensor((1, 36))
    g.op(B.CONCATENATION, [x, c], [cat], "ConcatenationOptions", Axis=-1)
    g.op(B.RESHAPE, [cat, shape], [y])
    return g, (1, 3, 4, 2)


def case_reshape_rank4_to_rank4(rng):
    g = Graph()
    x = g.tensor((1, 4, 6, 2))
    shape = g.tensor((4,), dtype=_I32, data=np.array([1, 8, 3, 2]))
    y = g.tensor((1, 8, 3, 2))
    g.op(B.RESHAPE, [x, shape], [y])
    return g, (1, 4, 6, 2)


def case_reshape_trivial_layouts(rng):
    """Reshapes where NHWC and NCHW flatten in the same order (no Transpose needed)."""
    g = Graph()
    x = g.tensor((1, 2, 3, 1))
    s1 = g.tensor((2,), dtype=_I32, data=np.array([1, 6]))
    flat = g.tensor((1, 6))
    s2 = g.tensor((4,), dtype=_I32, data=np.array([1, 1, 1, 6]))
    y = g.tensor((1, 1, 1, 6))
    g.op(B.RESHAPE, [x, s1], [flat])
    g.op(B.RESHAPE, [flat, s2], [y])
    return g, (1, 2, 3, 1)


def case_pad_depth_to_space_tanh(rng):
    g = Graph()
    x = g.tensor((1, 3, 3, 8))
    pads = g.tensor((4, 2), dtype=_I32, data=np.array([[0, 0], [1, 0], [0, 2], [0, 0]]))
    p = g.tensor((1, 4, 5, 8))
    d = g.tensor((1, 8, 10, 2))
    y = g.tensor((1, 8, 10, 2))
    g.op(B.PAD, [x, pads], [p], "PadOptions")
    g.op(B.DEPTH_TO_SPACE, [p], [d], "DepthToSpaceOptions", BlockSize=2)
    g.op(B.TANH, [d], [y])
    return g, (1, 3, 3, 8)


def case_unary_chain(rng):
    g = Graph()
    x = g.tensor((1, 4, 4, 3))
    a = g.tensor((1, 4, 4, 3))
    b = g.tensor((1, 4, 4, 3))
    c = g.tensor((1, 4, 4, 3))
    y = g.tensor((1, 4, 4, 3))
    g.op(B.RELU6, [x], [a])
    g.op(B.HARD_SWISH, [x], [b])
    g.op(B.LOGISTIC, [b], [c])
    g.op(B.ADD, [a, c], [y], "AddOptions")
    return g, (1, 4, 4, 3)


def _transpose_conv_bias(kernel: int, stride: int, size: int, out: int, padding: int):
    """MediaPipe's custom op; options: TfLitePadding (1 SAME, 2 VALID), stride w, stride h."""

    def case(rng):
        g = Graph()
        x = g.tensor((1, size, size, 4))
        w = g.tensor((3, kernel, kernel, 4), data=_rand(rng, 3, kernel, kernel, 4))
        bias = g.tensor((3,), data=_rand(rng, 3))
        y = g.tensor((1, out, out, 3))
        options = np.array([padding, stride, stride], "<i4").tobytes()
        g.custom_op("Convolution2DTransposeBias", [x, w, bias], [y], options)
        return g, (1, size, size, 4)

    return case


CASES = {
    "conv_same_stride2_relu6": case_conv_same_stride2_relu6,
    "conv_dilated_valid_fp16": case_conv_dilated_valid_fp16_weights,
    "depthwise_multiplier2": case_depthwise_multiplier2,
    "average_pool_same": case_average_pool_same,
    "max_pool_same": case_max_pool_same,
    "resize_half_pixel": _resize(False, True),
    "resize_align_corners": _resize(True, False),
    "resize_asymmetric": _resize(False, False),
    "add_broadcast_relu": case_add_broadcast_constant_relu,
    "mul_broadcast_rank4": case_mul_broadcast_rank4_constant,
    "concat_reshape": case_concat_channels_then_reshape,
    "reshape_rank4": case_reshape_rank4_to_rank4,
    "reshape_trivial_layouts": case_reshape_trivial_layouts,
    "pad_depth_to_space_tanh": case_pad_depth_to_space_tanh,
    "unary_chain": case_unary_chain,
}


# XNNPACK holds LiteRT's only implementation of MediaPipe's custom transposed convolution.
XNNPACK_CASES = {
    "transpose_conv_bias_k2_s2_same": _transpose_conv_bias(2, 2, 5, 10, 1),
    "transpose_conv_bias_k3_s2_same": _transpose_conv_bias(3, 2, 5, 10, 1),
    "transpose_conv_bias_k3_s2_valid": _transpose_conv_bias(3, 2, 5, 11, 2),
    "transpose_conv_bias_k4_s2_same": _transpose_conv_bias(4, 2, 4, 8, 1),
}


@pytest.mark.parametrize("case", list(XNNPACK_CASES), ids=list(XNNPACK_CASES))
def test_custom_operator_matches_litert_xnnpack(case):
    rng = np.random.default_rng(0)
    g, in_shape = XNNPACK_CASES[case](rng)
    g.inputs, g.outputs = [0], [len(g.tensors) - 1]
    model = g.build()
    x = _rand(rng, *in_shape)
    (ref,) = _litert(model, x, xnnpack=True)
    (got,) = _onnx(model, x)
    np.testing.assert_allclose(got, ref.transpose(0, 3, 1, 2), rtol=0, atol=OP_TOL)


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_operator_matches_litert(case):
    rng = np.random.default_rng(0)
    g, in_shape = CASES[case](rng)
    g.inputs, g.outputs = [0], [len(g.tensors) - 1]
    model = g.build()
    x = _rand(rng, *in_shape)
    (ref,) = _litert(model, x)
    (got,) = _onnx(model, x)
    if ref.ndim == 4:
        ref = ref.transpose(0, 3, 1, 2)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=OP_TOL)


@pytest.mark.parametrize(
    "case", ["conv_same_stride2_relu6", "add_broadcast_relu", "reshape_rank4", "unary_chain"]
)
def test_symbolic_batch(case):
    rng = np.random.default_rng(1)
    g, in_shape = CASES[case](rng)
    g.inputs, g.outputs = [0], [len(g.tensors) - 1]
    proto = convert_tflite(g.build())
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    x = _rand(rng, 3, *in_shape[1:]).transpose(0, 3, 1, 2)
    out = sess.run(None, {"t0": x})[0]
    assert out.shape[0] == 3
    for i in range(3):
        np.testing.assert_allclose(out[i : i + 1], sess.run(None, {"t0": x[i : i + 1]})[0])


def test_unsupported_operator():
    g = Graph()
    x = g.tensor((1, 10))
    y = g.tensor((1, 10))
    g.op(B.SOFTMAX, [x], [y], "SoftmaxOptions", Beta=1.0)
    g.inputs, g.outputs = [x], [y]
    with pytest.raises(ModelConversionError, match="SOFTMAX is not supported.*CONV_2D"):
        convert_tflite(g.build())


def test_not_a_tflite_file():
    with pytest.raises(ModelConversionError, match="not a TFLite model"):
        convert_tflite(b"\x00" * 64)
    with pytest.raises(ModelConversionError, match="not a TFLite model"):
        convert_tflite(b"")


def test_layout_transposes_only_where_needed():
    rng = np.random.default_rng(0)
    for case, expected in (("reshape_trivial_layouts", 0), ("reshape_rank4", 2)):
        g, _ = CASES[case](rng)
        g.inputs, g.outputs = [0], [len(g.tensors) - 1]
        ops = [n.op_type for n in convert_tflite(g.build()).graph.node]
        assert ops.count("Transpose") == expected, (case, ops)
