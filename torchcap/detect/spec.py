"""Detector spec files: how to feed an ONNX joint regressor and how to read its outputs.

A spec is a small YAML file (schema ``torchcap-detector`` version 1, see
``configs/detectors/blazepose_full.yaml`` for a commented example). It names

- the model: an installed model name (``torchcap models``) or a path to an
  ``.onnx`` file relative to the spec;
- the input: size, layout (``NCHW`` / ``NHWC``), colour order (``RGB`` / ``BGR``)
  and the value range that pixel values 0 and 255 map to;
- the outputs and their decoding (``regression``, ``heatmaps`` or ``both``),
  each output tensor named by its ONNX name or its 0-based position;
- the keypoint names, the 3D output (tensor, units, axes) and the ROI rule;
- the person detector used to find people (a mapping of its settings,
  ``blazepose`` for BlazePose's with its defaults, or ``null``: start from the
  whole frame) and the mapping file to torchcap's 16 joints.

Example:
    >>> spec = load_spec(default_spec_path())
    >>> spec.name, spec.decoding, spec.input.width, len(spec.keypoints)
    ('blazepose_full', 'both', 256, 33)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchcap.detect import _yaml as y
from torchcap.errors import ConfigError, InputFileError
from torchcap.paths import configs_dir

SPEC_FORMAT = "torchcap-detector"
SPEC_VERSION = 1
DEFAULT_SPEC = "blazepose_full.yaml"

LAYOUTS = ("NCHW", "NHWC")
COLOURS = ("RGB", "BGR")
DECODINGS = ("regression", "heatmaps", "both")
ACTIVATIONS = ("none", "sigmoid")
HEATMAP_METHODS = ("argmax", "soft_argmax", "refine")
COORD_UNITS = ("crop_pixels", "normalized")
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ROI_TRACKING = ("auxiliary", "keypoints")
AXES = ("x", "-x", "y", "-y", "z", "-z")
LANDMARK_FIELDS = ("x", "y", "z", "visibility", "presence")


def default_spec_path() -> Path:
    """The spec of the default detector (BlazePose GHUM full)."""
    return configs_dir() / "detectors" / DEFAULT_SPEC


@dataclass(frozen=True)
class InputSpec:
    """The model input.

    Attributes:
        width: Input width in pixels.
        height: Input height in pixels.
        layout: ``"NCHW"`` or ``"NHWC"``.
        colour: Channel order, ``"RGB"`` or ``"BGR"``.
        value_range: Values that pixel values 0 and 255 map to (linearly).
        tensor: Input tensor name or position.
        sample_offset: Crop pixel ``u`` samples the ROI at ``(u + sample_offset) / width``.
        coordinate_offset: The model reports a feature at crop pixel ``u`` as
            ``x = u + coordinate_offset`` (crop pixels; 0.5 when its pixels span
            ``[u, u + 1]``). Applies to regressed and heatmap positions alike.
    """

    width: int
    height: int
    layout: str
    colour: str
    value_range: tuple[float, float]
    tensor: str | int
    sample_offset: float
    coordinate_offset: float


@dataclass(frozen=True)
class LandmarkSpec:
    """A direct-regression output ``(N, count * stride)`` (or ``(N, count, stride)``).

    Attributes:
        tensor: Tensor name or position.
        count: Landmarks in the tensor (at least the number of keypoints).
        stride: Values per landmark.
        fields: Position of ``x``, ``y`` and optionally ``z``, ``visibility``,
            ``presence`` inside one landmark's values.
        units: ``"crop_pixels"`` or ``"normalized"`` (``[0, 1]`` across the crop).
        visibility: Activation of the visibility value.
        presence: Activation of the presence value.
    """

    tensor: str | int
    count: int
    stride: int
    fields: dict[str, int]
    units: str
    visibility: str
    presence: str


@dataclass(frozen=True)
class HeatmapSpec:
    """A heatmap output ``(N, K, h, w)`` (``NCHW``) or ``(N, h, w, K)`` (``NHWC``).

    Attributes:
        tensor: Tensor name or position.
        layout: ``"NCHW"`` or ``"NHWC"``.
        activation: Maps raw values to confidences in ``[0, 1]``.
        method: ``"argmax"`` or ``"soft_argmax"`` (decoding ``heatmaps``), ``"refine"``
            (decoding ``both``: refine the regressed landmarks in a window).
        window: Side of the refinement window in heatmap cells (odd).
        threshold: Refine only where the window's peak confidence reaches this.
        beta: Inverse temperature of the soft-argmax softmax over raw values.
        cell_offset: Cell ``i`` sits at ``(i + cell_offset) / w`` across the crop.
    """

    tensor: str | int
    layout: str
    activation: str
    method: str
    window: int
    threshold: float
    beta: float
    cell_offset: float


@dataclass(frozen=True)
class ScoreSpec:
    """A per-crop pose score ``(N, 1)``; ``activation`` turns it into a probability."""

    tensor: str | int
    activation: str


@dataclass(frozen=True)
class WorldSpec:
    """A root-relative 3D output ``(N, count * stride)``.

    Attributes:
        tensor: Tensor name or position.
        stride: Values per landmark (the first three are x, y, z).
        scale: Metres per model unit.
        axes: ``(3, 3)`` signed permutation, camera-aligned = ``axes @ model``.
        rotate_with_roi: Whether x, y are in the crop's rotated frame (undo the ROI angle).
    """

    tensor: str | int
    stride: int
    scale: float
    axes: np.ndarray
    rotate_with_roi: bool


@dataclass(frozen=True)
class SegmentationSpec:
    """A person-probability output ``(N, 1, h, w)`` or ``(N, h, w)`` in the crop frame.

    Attributes:
        tensor: The output.
        activation: Applied to the raw output.
        scales: Test-time augmentation: the map is the average over crops of these
            sizes (fractions of the tracked ROI, same centre and angle); ``(1.0,)``
            is the tracked crop alone.
        flip: Also average the maps of the mirrored crops.
    """

    tensor: str | int
    activation: str
    scales: tuple[float, ...] = (1.0,)
    flip: bool = False


@dataclass(frozen=True)
class RoiSpec:
    """How the crop follows the person.

    Attributes:
        scale: ROI side = ``2 |S - C| * scale`` (auxiliary) or box side * scale (keypoints).
        tracking: ``"auxiliary"``: from two landmarks ``center`` (C) and
            ``scale_point`` (S); ``"keypoints"``: from the confident keypoints' box.
        center: Landmark index of C (auxiliary tracking).
        scale_point: Landmark index of S (auxiliary tracking).
        min_score: Below this pose score the person is lost and re-detected.
        min_visibility: Keypoints at or above this confidence make the box (keypoints tracking).
    """

    scale: float
    tracking: str
    center: int
    scale_point: int
    min_score: float
    min_visibility: float


@dataclass(frozen=True)
class PersonDetectorSpec:
    """An SSD person detector (BlazePose's ``pose_detection`` model by default).

    Attributes:
        model: Installed model name or path to an ``.onnx`` file.
        input_size: Square input side in pixels (letterboxed).
        value_range: Values of pixel values 0 and 255.
        strides: Stride of each anchor layer.
        anchors_per_layer: Anchors per cell and layer.
        min_score: Detections below this probability are dropped.
        iou: Weighted-NMS overlap threshold.
        score_clip: Logits are clipped to ``[-score_clip, score_clip]``.
        num_keypoints: Keypoints per detection.
        center: Keypoint index of the ROI centre C.
        scale_point: Keypoint index of the ROI scale point S.
        roi_scale: ROI side = ``2 |S - C| * roi_scale``.
    """

    model: str
    input_size: int
    value_range: tuple[float, float]
    strides: tuple[int, ...]
    anchors_per_layer: int
    min_score: float
    iou: float
    score_clip: float
    num_keypoints: int
    center: int
    scale_point: int
    roi_scale: float


@dataclass(frozen=True)
class DetectorSpec:
    """A complete detector description (see the module docstring).

    Attributes:
        name: Short name.
        path: The spec file.
        model: Installed model name or absolute path of the ONNX file.
        input: The input.
        decoding: ``"regression"``, ``"heatmaps"`` or ``"both"``.
        keypoints: Keypoint names, in output order.
        landmarks: The regression output, if any.
        heatmaps: The heatmap output, if any.
        score: The pose score output, if any (else the mean keypoint confidence).
        world: The 3D output, if any.
        segmentation: The segmentation output, if any.
        roi: The ROI rule.
        person_detector: The person detector, or ``None`` to start from the whole frame.
        mapping: The mapping file to torchcap's joints.
    """

    name: str
    path: Path
    model: str
    input: InputSpec
    decoding: str
    keypoints: tuple[str, ...]
    landmarks: LandmarkSpec | None
    heatmaps: HeatmapSpec | None
    score: ScoreSpec | None
    world: WorldSpec | None
    segmentation: SegmentationSpec | None
    roi: RoiSpec
    person_detector: PersonDetectorSpec | None
    mapping: Path

    @property
    def num_keypoints(self) -> int:
        """Number of named keypoints ``K``."""
        return len(self.keypoints)


def _resolve_model(value: Any, base: Path, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}: expected an installed model name or a path to an .onnx file, "
                          f"got {value!r}")
    text = value.strip()
    if text.lower().endswith(".onnx") or "/" in text or os.sep in text:
        return str((base / os.path.expanduser(text)).resolve())
    return text


def _input(d: dict[str, Any], where: str) -> InputSpec:
    y.check_keys(d, ("width", "height", "layout", "colour", "range", "tensor", "sample_offset",
                     "coordinate_offset"), f"{where}: input")
    return InputSpec(
        width=y.integer(d.get("width"), f"{where}: input.width", lo=1),
        height=y.integer(d.get("height"), f"{where}: input.height", lo=1),
        layout=y.choice(d.get("layout", "NCHW"), LAYOUTS, f"{where}: input.layout"),
        colour=y.choice(d.get("colour", "RGB"), COLOURS, f"{where}: input.colour"),
        value_range=y.pair(d.get("range", [0.0, 1.0]), f"{where}: input.range"),
        tensor=y.tensor_ref(d.get("tensor", 0), f"{where}: input.tensor"),
        sample_offset=y.number(d.get("sample_offset", 0.0), f"{where}: input.sample_offset",
                               lo=-1.0, hi=1.0),
        coordinate_offset=y.number(d.get("coordinate_offset", 0.0),
                                   f"{where}: input.coordinate_offset", lo=-1.0, hi=1.0),
    )


def _landmarks(d: dict[str, Any], where: str, num_keypoints: int) -> LandmarkSpec:
    w = f"{where}: outputs.landmarks"
    y.check_keys(d, ("tensor", "count", "stride", "fields", "units", "visibility", "presence"), w)
    stride = y.integer(d.get("stride"), f"{w}.stride", lo=2)
    count = y.integer(d.get("count", num_keypoints), f"{w}.count", lo=num_keypoints)
    fields_raw = d.get("fields", {"x": 0, "y": 1})
    if not isinstance(fields_raw, dict):
        raise ConfigError(f"{w}.fields must map field names to positions, got {fields_raw!r}")
    y.check_keys(fields_raw, LANDMARK_FIELDS, f"{w}.fields")
    fields = {k: y.integer(v, f"{w}.fields.{k}") for k, v in fields_raw.items()}
    if "x" not in fields or "y" not in fields:
        raise ConfigError(f"{w}.fields needs at least x and y")
    if any(v >= stride for v in fields.values()):
        raise ConfigError(f"{w}.fields: positions must be below the stride {stride}, got {fields}")
    return LandmarkSpec(
        tensor=y.tensor_ref(d.get("tensor", 0), f"{w}.tensor"),
        count=count,
        stride=stride,
        fields=fields,
        units=y.choice(d.get("units", "crop_pixels"), COORD_UNITS, f"{w}.units"),
        visibility=y.choice(d.get("visibility", "sigmoid"), ACTIVATIONS, f"{w}.visibility"),
        presence=y.choice(d.get("presence", "sigmoid"), ACTIVATIONS, f"{w}.presence"),
    )


def _heatmaps(d: dict[str, Any], where: str) -> HeatmapSpec:
    w = f"{where}: outputs.heatmaps"
    y.check_keys(d, ("tensor", "layout", "activation", "method", "window", "threshold", "beta",
                     "cell_offset"), w)
    window = y.integer(d.get("window", 7), f"{w}.window", lo=1)
    if window % 2 == 0:
        raise ConfigError(f"{w}.window must be odd, got {window}")
    return HeatmapSpec(
        tensor=y.tensor_ref(d.get("tensor"), f"{w}.tensor"),
        layout=y.choice(d.get("layout", "NCHW"), LAYOUTS, f"{w}.layout"),
        activation=y.choice(d.get("activation", "sigmoid"), ACTIVATIONS, f"{w}.activation"),
        method=y.choice(d.get("method", "argmax"), HEATMAP_METHODS, f"{w}.method"),
        window=window,
        threshold=y.number(d.get("threshold", 0.5), f"{w}.threshold", lo=0.0, hi=1.0),
        beta=y.number(d.get("beta", 1.0), f"{w}.beta", lo=1e-6),
        cell_offset=y.number(d.get("cell_offset", 0.0), f"{w}.cell_offset", lo=-1.0, hi=1.0),
    )


def _axes(value: Any, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{where}: expected three of {', '.join(AXES)}, got {value!r}")
    names = [y.choice(v, AXES, where) for v in value]
    if sorted(n[-1] for n in names) != ["x", "y", "z"]:
        raise ConfigError(f"{where}: each of x, y, z must appear once, got {value!r}")
    mat = np.zeros((3, 3))
    for row, name in enumerate(names):
        mat[row, "xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    mat.setflags(write=False)
    return mat


def _world(d: dict[str, Any], where: str) -> WorldSpec:
    w = f"{where}: outputs.world"
    y.check_keys(d, ("tensor", "stride", "units", "axes", "rotate_with_roi"), w)
    units = y.choice(d.get("units", "m"), tuple(LENGTH_UNITS), f"{w}.units")
    rotate = d.get("rotate_with_roi", False)
    if not isinstance(rotate, bool):
        raise ConfigError(f"{w}.rotate_with_roi must be true or false, got {rotate!r}")
    return WorldSpec(
        tensor=y.tensor_ref(d.get("tensor"), f"{w}.tensor"),
        stride=y.integer(d.get("stride", 3), f"{w}.stride", lo=3),
        scale=LENGTH_UNITS[units],
        axes=_axes(d.get("axes", ["x", "y", "z"]), f"{w}.axes"),
        rotate_with_roi=rotate,
    )


def _score(d: dict[str, Any], where: str, key: str) -> tuple[str | int, str]:
    w = f"{where}: outputs.{key}"
    y.check_keys(d, ("tensor", "activation"), w)
    default = "none" if key == "score" else "sigmoid"
    return (y.tensor_ref(d.get("tensor"), f"{w}.tensor"),
            y.choice(d.get("activation", default), ACTIVATIONS, f"{w}.activation"))


def _segmentation(d: dict[str, Any], where: str) -> SegmentationSpec:
    w = f"{where}: outputs.segmentation"
    y.check_keys(d, ("tensor", "activation", "scales", "flip"), w)
    base = _score({k: v for k, v in d.items() if k in ("tensor", "activation")}, where,
                  "segmentation")
    raw = d.get("scales", [1.0])
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{w}.scales: expected a list of crop sizes such as [1.0, 0.85], "
                          f"got {raw!r}")
    scales = tuple(y.number(v, f"{w}.scales", lo=0.25, hi=4.0) for v in raw)
    if 1.0 not in scales:
        raise ConfigError(f"{w}.scales must include 1.0 (the tracked crop), got {list(scales)}")
    flip = d.get("flip", False)
    if not isinstance(flip, bool):
        raise ConfigError(f"{w}.flip: expected true or false, got {flip!r}")
    return SegmentationSpec(*base, scales=tuple(dict.fromkeys(scales)), flip=flip)


def _roi(d: dict[str, Any], where: str, count: int) -> RoiSpec:
    w = f"{where}: roi"
    y.check_keys(d, ("scale", "tracking", "center", "scale_point", "min_score",
                     "min_visibility"), w)
    tracking = y.choice(d.get("tracking", "keypoints"), ROI_TRACKING, f"{w}.tracking")
    center = y.integer(d.get("center", 0), f"{w}.center")
    scale_point = y.integer(d.get("scale_point", 0), f"{w}.scale_point")
    if tracking == "auxiliary" and ("center" not in d or "scale_point" not in d):
        raise ConfigError(f"{w}: auxiliary tracking needs 'center' and 'scale_point' landmarks")
    if tracking == "auxiliary" and max(center, scale_point) >= count:
        raise ConfigError(f"{w}: landmarks {center}, {scale_point} are beyond the {count} the "
                          "model outputs")
    return RoiSpec(
        scale=y.number(d.get("scale", 1.25), f"{w}.scale", lo=0.1, hi=10.0),
        tracking=tracking,
        center=center,
        scale_point=scale_point,
        min_score=y.number(d.get("min_score", 0.5), f"{w}.min_score", lo=0.0, hi=1.0),
        min_visibility=y.number(d.get("min_visibility", 0.3), f"{w}.min_visibility",
                                lo=0.0, hi=1.0),
    )


def _person(d: dict[str, Any], where: str, base: Path) -> PersonDetectorSpec:
    w = f"{where}: person_detector"
    y.check_keys(d, ("model", "input_size", "range", "strides", "anchors_per_layer", "min_score",
                     "iou", "score_clip", "num_keypoints", "center", "scale_point", "roi_scale"), w)
    strides = d.get("strides", [8, 16, 32, 32, 32])
    if not isinstance(strides, list) or not strides:
        raise ConfigError(f"{w}.strides must be a list of integers, got {strides!r}")
    num_kp = y.integer(d.get("num_keypoints", 4), f"{w}.num_keypoints", lo=2)
    center = y.integer(d.get("center", 0), f"{w}.center")
    scale_point = y.integer(d.get("scale_point", 1), f"{w}.scale_point")
    if max(center, scale_point) >= num_kp:
        raise ConfigError(f"{w}: center/scale_point must be below num_keypoints {num_kp}")
    return PersonDetectorSpec(
        model=_resolve_model(d.get("model", "pose_detection"), base, f"{w}.model"),
        input_size=y.integer(d.get("input_size", 224), f"{w}.input_size", lo=8),
        value_range=y.pair(d.get("range", [-1.0, 1.0]), f"{w}.range"),
        strides=tuple(y.integer(s, f"{w}.strides", lo=1) for s in strides),
        anchors_per_layer=y.integer(d.get("anchors_per_layer", 2), f"{w}.anchors_per_layer",
                                    lo=1),
        min_score=y.number(d.get("min_score", 0.5), f"{w}.min_score", lo=0.0, hi=1.0),
        iou=y.number(d.get("iou", 0.3), f"{w}.iou", lo=0.0, hi=1.0),
        score_clip=y.number(d.get("score_clip", 100.0), f"{w}.score_clip", lo=1.0),
        num_keypoints=num_kp,
        center=center,
        scale_point=scale_point,
        roi_scale=y.number(d.get("roi_scale", 1.25), f"{w}.roi_scale", lo=0.1, hi=10.0),
    )


TOP_KEYS = ("format", "version", "name", "model", "input", "decoding", "keypoints", "outputs",
            "roi", "person_detector", "mapping")
OUTPUT_KEYS = ("landmarks", "heatmaps", "score", "world", "segmentation")


def load_spec(path: str | os.PathLike[str] | None = None) -> DetectorSpec:
    """Read and validate a detector spec file.

    Args:
        path: The YAML file; ``None`` for :func:`default_spec_path`.

    Returns:
        The validated :class:`DetectorSpec`.

    Raises:
        InputFileError: If the file is missing or not YAML.
        ConfigError: If a key is unknown, a value invalid or the outputs do not fit the decoding.
    """
    p = Path(path) if path is not None else default_spec_path()
    if not p.is_file():
        raise InputFileError(f"{p}: no such detector spec file; check the --detector path")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise InputFileError(f"{p}: cannot read the detector spec as YAML ({msg})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: a detector spec must be a YAML mapping")
    where = str(p)
    y.check_keys(data, TOP_KEYS, where)
    if data.get("format") != SPEC_FORMAT or data.get("version") != SPEC_VERSION:
        raise ConfigError(f"{where}: expected 'format: {SPEC_FORMAT}' and 'version: "
                          f"{SPEC_VERSION}', got {data.get('format')!r} {data.get('version')!r}")
    base = p.resolve().parent
    kps = data.get("keypoints")
    if not isinstance(kps, list) or not kps or not all(isinstance(k, str) for k in kps) \
            or len(set(kps)) != len(kps):
        raise ConfigError(f"{where}: 'keypoints' must be a list of distinct names")
    keypoints = tuple(kps)
    decoding = y.choice(data.get("decoding"), DECODINGS, f"{where}: decoding")
    outputs = y.section(data, "outputs", where) or {}
    y.check_keys(outputs, OUTPUT_KEYS, f"{where}: outputs")

    def sub(key: str) -> dict[str, Any] | None:
        return y.section(outputs, key, f"{where}: outputs", required=False)

    lm_d, hm_d, sc_d, wo_d, sg_d = (sub(k) for k in OUTPUT_KEYS)
    landmarks = _landmarks(lm_d, where, len(keypoints)) if lm_d is not None else None
    heatmaps = _heatmaps(hm_d, where) if hm_d is not None else None
    if decoding in ("regression", "both") and landmarks is None:
        raise ConfigError(f"{where}: decoding {decoding!r} needs outputs.landmarks")
    if decoding in ("heatmaps", "both") and heatmaps is None:
        raise ConfigError(f"{where}: decoding {decoding!r} needs outputs.heatmaps")
    if heatmaps is not None and decoding == "both" and heatmaps.method != "refine":
        raise ConfigError(f"{where}: decoding 'both' refines the regression: set "
                          "outputs.heatmaps.method to 'refine'")
    if heatmaps is not None and decoding == "heatmaps" and heatmaps.method == "refine":
        raise ConfigError(f"{where}: decoding 'heatmaps' needs outputs.heatmaps.method argmax "
                          "or soft_argmax")
    score = ScoreSpec(*_score(sc_d, where, "score")) if sc_d is not None else None
    seg = _segmentation(sg_d, where) if sg_d is not None else None
    world = _world(wo_d, where) if wo_d is not None else None
    count = landmarks.count if landmarks is not None else len(keypoints)
    roi = _roi(y.section(data, "roi", where, required=False) or {}, where, count)
    if roi.tracking == "auxiliary" and landmarks is None:
        raise ConfigError(f"{where}: roi.tracking 'auxiliary' needs outputs.landmarks")
    if isinstance(data.get("person_detector"), str):
        # `person_detector: blazepose` is BlazePose's detector with its defaults.
        y.choice(data["person_detector"], ("blazepose",), f"{where}: person_detector")
        person_d: dict[str, Any] | None = {}
    else:
        person_d = y.section(data, "person_detector", where, required=False)
    mapping = data.get("mapping")
    if not isinstance(mapping, str) or not mapping:
        raise ConfigError(f"{where}: 'mapping' must name the mapping file (relative to the spec)")
    name = data.get("name", p.stem)
    return DetectorSpec(
        name=str(name),
        path=p.resolve(),
        model=_resolve_model(data.get("model"), base, f"{where}: model"),
        input=_input(y.section(data, "input", where) or {}, where),
        decoding=decoding,
        keypoints=keypoints,
        landmarks=landmarks,
        heatmaps=heatmaps,
        score=score,
        world=world,
        segmentation=seg,
        roi=roi,
        person_detector=_person(person_d, where, base) if person_d is not None else None,
        mapping=(base / os.path.expanduser(mapping)).resolve(),
    )
