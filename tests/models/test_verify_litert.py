"""The converted ONNX models match the TFLite originals run by the LiteRT interpreter.

Reference: LiteRT's own TFLite kernels (no XNNPACK delegate), the definition of the models'
arithmetic; XNNPACK reorders float sums and differs from them by about as much as the ONNX models
do (see the figures in ../shared/docs/joint-detector.md). The selfie-segmentation model needs the
XNNPACK delegate: only it implements MediaPipe's custom ``Convolution2DTransposeBias``.
Inputs are real person images from ../shared/data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from helpers import skip_or_fail

from torchcap.models.cache import TFLITE_DIR

# Tolerances (absolute, float32), a margin above the figures of the shared doc
# (landmarks <= 1.6e-3 px, world landmarks 2e-5 m, heatmaps 2e-4).
LANDMARK_TOL_PX = 2e-3  # x, y, z of the 39 landmarks, 256-px crop units
LANDMARK_LOGIT_TOL = 2e-3  # visibility and presence logits
POSE_SCORE_TOL = 1e-5  # pose score, a probability
WORLD_TOL_M = 3e-5  # world landmarks, metres
HEATMAP_TOL = 3e-4  # heatmap logits
SEG_LOGIT_RTOL = 5e-4  # landmark model's segmentation logits, relative to max |logit| (~1e3)
# Detector regressors reach ~800 px on far anchors; XNNPACK itself differs from the reference
# kernels by 2.7e-3 px and 7.6e-4 there.
DETECTOR_REG_TOL_PX = 4e-3  # box and keypoint regressors, 224-px units
DETECTOR_LOGIT_TOL = 2e-3  # detection score logits
SELFIE_PROB_TOL = 2e-4  # selfie segmentation person probability

THREADS = 2


def _interpreter_cls():
    try:
        from ai_edge_litert.interpreter import Interpreter, OpResolverType
    except ImportError:
        skip_or_fail("ai-edge-litert is not installed (pip install -e '.[dev]')")
    return Interpreter, OpResolverType


def _litert(path: Path, frames: np.ndarray, *, xnnpack: bool) -> list[np.ndarray]:
    """Run a TFLite model frame by frame; outputs stacked, rank-4 ones moved to NCHW."""
    interpreter_cls, resolver = _interpreter_cls()
    kwargs = (
        {}
        if xnnpack
        else {"experimental_op_resolver_type": resolver.BUILTIN_WITHOUT_DEFAULT_DELEGATES}
    )
    it = interpreter_cls(model_path=str(path), num_threads=THREADS, **kwargs)
    it.allocate_tensors()
    inp = it.get_input_details()[0]["index"]
    outs: list[list[np.ndarray]] = []
    for frame in frames:
        it.set_tensor(inp, frame[None])
        it.invoke()
        outs.append([it.get_tensor(o["index"]).copy() for o in it.get_output_details()])
    stacked = [np.concatenate(k) for k in zip(*outs, strict=True)]
    return [a.transpose(0, 3, 1, 2) if a.ndim == 4 else a for a in stacked]


def _session(path: Path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = THREADS
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _onnx(path: Path, frames: np.ndarray) -> list[np.ndarray]:
    """Run the ONNX model frame by frame on NHWC frames; outputs stacked."""
    sess = _session(path)
    name = sess.get_inputs()[0].name
    outs = [sess.run(None, {name: f[None].transpose(0, 3, 1, 2)}) for f in frames]
    return [np.concatenate(k) for k in zip(*outs, strict=True)]


def _maxabs(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.abs(a - b).max())


def test_landmark_model_matches_litert(installed_models, landmark_inputs):
    name = "pose_landmark_full"
    ref = _litert(installed_models / TFLITE_DIR / f"{name}.tflite", landmark_inputs, xnnpack=False)
    got = _onnx(installed_models / f"{name}.onnx", landmark_inputs)
    # the crops hold a person: the model says so
    assert (ref[1] > 0.5).all()
    lm, lm_ref = got[0].reshape(-1, 39, 5), ref[0].reshape(-1, 39, 5)
    diffs = {
        "landmarks xyz px": _maxabs(lm[..., :3], lm_ref[..., :3]),
        "visibility/presence logits": _maxabs(lm[..., 3:], lm_ref[..., 3:]),
        "pose score": _maxabs(got[1], ref[1]),
        "segmentation logits (rel)": _maxabs(got[2], ref[2]) / float(np.abs(ref[2]).max()),
        "heatmap logits": _maxabs(got[3], ref[3]),
        "world landmarks m": _maxabs(got[4], ref[4]),
    }
    print(diffs)
    assert diffs["landmarks xyz px"] <= LANDMARK_TOL_PX
    assert diffs["visibility/presence logits"] <= LANDMARK_LOGIT_TOL
    assert diffs["pose score"] <= POSE_SCORE_TOL
    assert diffs["segmentation logits (rel)"] <= SEG_LOGIT_RTOL
    assert diffs["heatmap logits"] <= HEATMAP_TOL
    assert diffs["world landmarks m"] <= WORLD_TOL_M


def test_detector_matches_litert(installed_models, detector_inputs):
    name = "pose_detection"
    ref = _litert(installed_models / TFLITE_DIR / f"{name}.tflite", detector_inputs, xnnpack=False)
    got = _onnx(installed_models / f"{name}.onnx", detector_inputs)
    assert got[0].shape == (len(detector_inputs), 2254, 12)
    assert got[1].shape == (len(detector_inputs), 2254, 1)
    # every frame holds a person: some anchor scores above 0.5
    assert (ref[1].max(axis=(1, 2)) > 0.0).all()
    diffs = {"regressors px": _maxabs(got[0], ref[0]), "score logits": _maxabs(got[1], ref[1])}
    print(diffs)
    assert diffs["regressors px"] <= DETECTOR_REG_TOL_PX
    assert diffs["score logits"] <= DETECTOR_LOGIT_TOL


def test_segmentation_matches_litert(installed_models, landmark_inputs):
    """On the person crops (the segmentation model is run on the tracked ROI)."""
    name = "selfie_segmentation"
    ref = _litert(installed_models / TFLITE_DIR / f"{name}.tflite", landmark_inputs, xnnpack=True)
    got = _onnx(installed_models / f"{name}.onnx", landmark_inputs)
    assert got[0].shape == (len(landmark_inputs), 1, 256, 256)
    # a person covers part of each frame, not all of it
    person = (ref[0] > 0.5).mean(axis=(1, 2, 3))
    assert ((person > 0.02) & (person < 0.8)).all(), person
    diff = _maxabs(got[0], ref[0])
    print({"person probability": diff})
    assert diff <= SELFIE_PROB_TOL


@pytest.mark.parametrize(
    ("name", "size"),
    [("pose_landmark_full", 256), ("pose_detection", 224), ("selfie_segmentation", 256)],
)
def test_symbolic_batch(installed_models, name, size):
    """Batch 4 in one call gives the per-frame results; the ONNX file declares N symbolic."""
    path = installed_models / f"{name}.onnx"
    model = onnx.load(str(path), load_external_data=False)
    dims = model.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param == "N" and [d.dim_value for d in dims[1:]] == [3, size, size]
    for out in model.graph.output:
        assert out.type.tensor_type.shape.dim[0].dim_param == "N"
    rng = np.random.default_rng(0)
    x = rng.random((4, 3, size, size), dtype=np.float32)
    sess = _session(path)
    batched = sess.run(None, {"input_1": x})
    for i in range(4):
        single = sess.run(None, {"input_1": x[i : i + 1]})
        for b, s in zip(batched, single, strict=True):
            np.testing.assert_allclose(b[i : i + 1], s, rtol=1e-4, atol=1e-4)


def test_onnx_files_are_valid(installed_models):
    for name in ("pose_landmark_full", "pose_detection", "selfie_segmentation"):
        model = onnx.load(str(installed_models / f"{name}.onnx"))
        onnx.checker.check_model(model, full_check=True)
        assert model.opset_import[0].version == 17
