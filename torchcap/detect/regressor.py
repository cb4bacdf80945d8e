"""The generic ONNX joint regressor: crops in, keypoints in crop coordinates out.

:func:`decode_outputs` is the functional core (raw output arrays to a
:class:`CropLandmarks`, following a :class:`~torchcap.detect.spec.DetectorSpec`);
:class:`JointRegressor` holds the onnxruntime session and calls it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchcap.detect.heatmaps import (
    activate,
    heatmap_argmax,
    heatmap_soft_argmax,
    refine_with_heatmaps,
)
from torchcap.detect.session import input_name, open_session, output_index, resolve_model
from torchcap.detect.spec import DetectorSpec
from torchcap.errors import ConfigError, ShapeError


@dataclass(frozen=True)
class CropLandmarks:
    """Decoded outputs for a batch of ``B`` crops, all in the crop frame.

    Attributes:
        points: ``(B, L, 2)`` normalised crop positions on the sample grid of
            :mod:`~torchcap.detect.roi` (``L`` >= ``K``: extra
            landmarks such as BlazePose's auxiliary ROI points follow the keypoints).
        z: ``(B, L)`` depth in the units of ``points`` (crop widths), or ``None``.
        visibility: ``(B, L)`` in ``[0, 1]``.
        presence: ``(B, L)`` in ``[0, 1]``.
        score: ``(B,)`` pose score (a probability).
        world: ``(B, L3, 3)`` 3D landmarks in metres, camera-aligned axes but in the
            crop's rotated frame, or ``None``.
        segmentation: ``(B, h, w)`` person probability in the crop, or ``None``.
    """

    points: np.ndarray
    z: np.ndarray | None
    visibility: np.ndarray
    presence: np.ndarray
    score: np.ndarray
    world: np.ndarray | None
    segmentation: np.ndarray | None


def preprocess(crops: np.ndarray, spec: DetectorSpec) -> np.ndarray:
    """Turn BGR uint8 crops into the model's input tensor.

    Args:
        crops: ``(B, H, W, 3)`` uint8 crops in OpenCV's BGR order, ``H x W`` the spec's input.
        spec: The detector spec.

    Returns:
        ``(B, 3, H, W)`` (``NCHW``) or ``(B, H, W, 3)`` (``NHWC``) float32 tensor.

    Raises:
        ShapeError: If the crops do not have the input size.
    """
    inp = spec.input
    if crops.ndim != 4 or crops.shape[1:] != (inp.height, inp.width, 3):
        raise ShapeError(f"crops must have shape (B, {inp.height}, {inp.width}, 3), "
                         f"got {crops.shape}")
    x = crops[..., ::-1] if inp.colour == "RGB" else crops
    lo, hi = inp.value_range
    t = x.astype(np.float32) * np.float32((hi - lo) / 255.0) + np.float32(lo)
    if inp.layout == "NCHW":
        t = t.transpose(0, 3, 1, 2)
    return np.ascontiguousarray(t)


def _landmark_array(raw: np.ndarray, count: int, stride: int, where: str) -> np.ndarray:
    b = raw.shape[0]
    if raw.size != b * count * stride:
        raise ShapeError(f"{where}: expected {count} x {stride} values per crop, got shape "
                         f"{raw.shape}")
    return np.asarray(raw, dtype=np.float64).reshape(b, count, stride)


def _heatmaps_nchw(raw: np.ndarray, layout: str) -> np.ndarray:
    if raw.ndim != 4:
        raise ShapeError(f"heatmaps must be 4-dimensional, got shape {raw.shape}")
    return raw if layout == "NCHW" else raw.transpose(0, 3, 1, 2)


def decode_outputs(outputs: Sequence[np.ndarray | None], spec: DetectorSpec) -> CropLandmarks:
    """Decode raw model outputs following the spec.

    Args:
        outputs: The model's outputs in the session's order (unneeded ones may be ``None``).
        spec: The detector spec (tensor references must already be positions, see
            :meth:`JointRegressor.positions`, or valid positions in ``outputs``).

    Returns:
        The :class:`CropLandmarks`.

    Raises:
        ShapeError: If an output has the wrong size.
    """

    def get(ref: str | int) -> np.ndarray:
        arr = outputs[ref] if isinstance(ref, int) and ref < len(outputs) else None
        if arr is None:
            raise ConfigError(f"output {ref!r} was not computed; resolve names to positions")
        return arr

    k = spec.num_keypoints
    lm, hm_spec = spec.landmarks, spec.heatmaps
    points: np.ndarray
    z = None
    if lm is not None:
        arr = _landmark_array(get(lm.tensor), lm.count, lm.stride, "landmarks")
        b = arr.shape[0]
        size = (np.array([spec.input.width, spec.input.height], dtype=np.float64)
                if lm.units == "crop_pixels" else np.ones(2))
        points = np.stack([arr[..., lm.fields["x"]], arr[..., lm.fields["y"]]], axis=-1) / size
        if "z" in lm.fields:
            z = arr[..., lm.fields["z"]] / size[0]
        ones = np.ones(arr.shape[:2])
        vis = activate(arr[..., lm.fields["visibility"]], lm.visibility) \
            if "visibility" in lm.fields else ones
        pres = activate(arr[..., lm.fields["presence"]], lm.presence) \
            if "presence" in lm.fields else ones
    else:
        vis = pres = np.empty(0)
        points = np.empty((0, 0, 0))
        b = -1
    if hm_spec is not None and spec.decoding in ("heatmaps", "both"):
        hm = _heatmaps_nchw(get(hm_spec.tensor), hm_spec.layout)
        if spec.decoding == "both":
            n = min(points.shape[1], hm.shape[1])
            points = points.copy()
            points[:, :n] = refine_with_heatmaps(
                points[:, :n], hm[:, :n], window=hm_spec.window, threshold=hm_spec.threshold,
                activation=hm_spec.activation, cell_offset=hm_spec.cell_offset)
        else:
            if hm.shape[1] < k:
                raise ShapeError(f"heatmaps have {hm.shape[1]} channels for {k} keypoints")
            if hm_spec.method == "soft_argmax":
                xy, conf = heatmap_soft_argmax(hm[:, :k], beta=hm_spec.beta,
                                               activation=hm_spec.activation,
                                               cell_offset=hm_spec.cell_offset)
            else:
                xy, conf = heatmap_argmax(hm[:, :k], activation=hm_spec.activation,
                                          cell_offset=hm_spec.cell_offset)
            if lm is None:
                b = hm.shape[0]
                points, vis, pres = xy, conf, np.ones_like(conf)
            else:
                points, vis = points.copy(), vis.copy()
                points[:, :k], vis[:, :k] = xy, conf
    shift = spec.input.coordinate_offset - spec.input.sample_offset
    if shift:
        # From the model's coordinates to the sample grid: a feature at crop pixel u sits
        # at (u + sample_offset) / W, the model says u + coordinate_offset.
        points = points - shift / np.array([spec.input.width, spec.input.height])
    if spec.score is not None:
        raw_score = np.asarray(get(spec.score.tensor), dtype=np.float64).reshape(b, -1)[:, 0]
        score = activate(raw_score, spec.score.activation)
    else:
        score = (vis[:, :k] * pres[:, :k]).mean(axis=1)
    world = None
    if spec.world is not None:
        wraw = np.asarray(get(spec.world.tensor), dtype=np.float64).reshape(b, -1)
        if wraw.shape[1] % spec.world.stride:
            raise ShapeError(f"world output of shape {wraw.shape} is not a multiple of stride "
                             f"{spec.world.stride}")
        w3 = wraw.reshape(b, -1, spec.world.stride)[..., :3] * spec.world.scale
        world = w3 @ spec.world.axes.T
    seg = None
    if spec.segmentation is not None:
        sraw = np.asarray(get(spec.segmentation.tensor))
        sraw = sraw.reshape(b, *[d for d in sraw.shape[1:] if d != 1])
        if sraw.ndim != 3:
            raise ShapeError(f"segmentation must be (B, 1, h, w) or (B, h, w), got {sraw.shape}")
        seg = activate(sraw, spec.segmentation.activation).astype(np.float32)
    return CropLandmarks(points=points, z=z, visibility=vis, presence=pres, score=score,
                         world=world, segmentation=seg)


class JointRegressor:
    """An ONNX joint regressor driven by a :class:`~torchcap.detect.spec.DetectorSpec`.

    Args:
        spec: The detector spec.
        session: An onnxruntime session of the spec's model.
        segmentation: Compute and decode the segmentation output (if the spec has one).

    Raises:
        ConfigError: If the spec names tensors the model does not have.
    """

    def __init__(self, spec: DetectorSpec, session: Any, *, segmentation: bool = False) -> None:
        self.spec = spec
        self.session = session
        where = str(spec.path)
        self.input_name = input_name(session, spec.input.tensor, where)
        refs: dict[str, str | int] = {}
        if spec.landmarks is not None:
            refs["landmarks"] = spec.landmarks.tensor
        if spec.heatmaps is not None and spec.decoding != "regression":
            refs["heatmaps"] = spec.heatmaps.tensor
        if spec.score is not None:
            refs["score"] = spec.score.tensor
        if spec.world is not None:
            refs["world"] = spec.world.tensor
        if spec.segmentation is not None and segmentation:
            refs["segmentation"] = spec.segmentation.tensor
        self.positions = {k: output_index(session, r, f"{where}: outputs.{k}")
                          for k, r in refs.items()}
        outs = session.get_outputs()
        self._fetch = sorted(set(self.positions.values()))
        self._names = [outs[i].name for i in self._fetch]
        self._num_outputs = len(outs)
        self._spec_by_pos = _with_positions(spec, self.positions, segmentation)

    @classmethod
    def from_spec(cls, spec: DetectorSpec, models_dir: str | os.PathLike[str] | None = None, *,
                  threads: int | None = None, segmentation: bool = False,
                  log: Callable[[str], Any] = print) -> JointRegressor:
        """Open the spec's model (installing it on first use) and build the regressor."""
        path = resolve_model(spec.model, models_dir, log=log)
        return cls(spec, open_session(path, threads), segmentation=segmentation)

    def run(self, tensor: np.ndarray) -> list[np.ndarray | None]:
        """Run the model on a preprocessed tensor; outputs in session order (unneeded: None)."""
        got = self.session.run(self._names, {self.input_name: tensor})
        full: list[np.ndarray | None] = [None] * self._num_outputs
        for pos, arr in zip(self._fetch, got, strict=True):
            full[pos] = arr
        return full

    def decode(self, outputs: Sequence[np.ndarray | None]) -> CropLandmarks:
        """Decode the outputs of :meth:`run`."""
        return decode_outputs(outputs, self._spec_by_pos)

    def __call__(self, crops: np.ndarray) -> CropLandmarks:
        """Preprocess, run and decode ``(B, H, W, 3)`` BGR uint8 crops."""
        return self.decode(self.run(preprocess(crops, self.spec)))


def _with_positions(spec: DetectorSpec, pos: dict[str, int], segmentation: bool) -> DetectorSpec:
    """A copy of ``spec`` whose tensor references are output positions."""
    from dataclasses import replace

    kw: dict[str, Any] = {}
    if spec.landmarks is not None:
        kw["landmarks"] = replace(spec.landmarks, tensor=pos["landmarks"])
    if spec.heatmaps is not None:
        kw["heatmaps"] = (replace(spec.heatmaps, tensor=pos["heatmaps"])
                          if "heatmaps" in pos else None)
    if spec.score is not None:
        kw["score"] = replace(spec.score, tensor=pos["score"])
    if spec.world is not None:
        kw["world"] = replace(spec.world, tensor=pos["world"])
    kw["segmentation"] = (replace(spec.segmentation, tensor=pos["segmentation"])
                          if spec.segmentation is not None and segmentation else None)
    return replace(spec, **kw)
