"""Score a predicted sequence against ground truth: load the files, evaluate, report.

The library side of ``torchcap eval``. :func:`load_prediction` reads a folder
written by ``torchcap fit`` (``motion.npz``, ``surface.npz`` or
``meshes/frame_*.ply``, ``silhouettes.npz``), :func:`load_ground_truth` reads the
``gt.npz`` of ``torchcap synth``, and :func:`evaluate` computes every metric of
:mod:`torchcap.eval.metrics` for which both sides have data. File layouts are in
docs/formats.md.

Shapes: ``N`` frames, ``J = 16`` joints (torchcap's order), ``V`` vertices,
``F`` faces, ``H x W`` masks. Errors are reported in millimetres (joints and
surfaces), pixels (``err2d``) or as fractions (``pck``, ``iou``).

Example:
    >>> import numpy as np
    >>> g = np.random.default_rng(0).normal(size=(4, 16, 3))
    >>> gt = GroundTruth(path=Path("gt.npz"), num_frames=4, joints3d=g)
    >>> pred = Prediction(path=Path("pred"), frames={"motion.npz": 4},
    ...                   joints3d=g + [0.01, 0.0, 0.0])
    >>> report = evaluate(pred, gt)
    >>> round(report.summary["mpjpe"]["mean"], 6), round(report.summary["rr_mpjpe"]["mean"], 6)
    (10.0, 0.0)
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchcap._checks import nonfinite_frames
from torchcap._version import __version__
from torchcap.atomic import atomic_write_text
from torchcap.errors import ConfigError, InputFileError
from torchcap.eval.metrics import (
    acceleration_error,
    chamfer_distance,
    jitter,
    joint_errors_2d,
    mask_iou,
    mpjpe,
    pa_mpjpe,
    pck,
    root_relative_mpjpe,
    vertex_errors,
)
from torchcap.io.masks import unpack_masks
from torchcap.io.mesh import load_mesh, one_line
from torchcap.rig.joints import JOINT_NAMES, NUM_JOINTS

METRIC_UNITS: dict[str, str] = {
    "mpjpe": "mm",
    "rr_mpjpe": "mm",
    "pa_mpjpe": "mm",
    "err2d": "px",
    "pck": "fraction",
    "iou": "ratio",
    "v2v": "mm",
    "chamfer": "mm",
    "accel_error": "mm/frame^2",
    "jitter": "mm/frame^2",
}
"""Every metric ``torchcap eval`` can report, in report order, with its unit."""

PER_JOINT_METRICS: tuple[str, ...] = ("mpjpe", "rr_mpjpe", "pa_mpjpe", "err2d")
"""Metrics that also get a per-joint breakdown."""

ROOT_JOINT = 0  # pelvis: the root of root-relative errors
MOTION, SURFACE, MESHES, SILHOUETTES, GT, TEMPLATE = (
    "motion.npz", "surface.npz", "meshes", "silhouettes.npz", "gt.npz", "template.npz")
_MM = 1000.0  # metres to millimetres


@dataclass
class Prediction:
    """A predicted sequence; any field may be absent.

    Attributes:
        path: The folder (or ``motion.npz`` file) it was read from.
        frames: Frame count of each file read, keyed by its name relative to
            ``path`` (``"motion.npz"``, ``"surface.npz"``, ``"meshes/"``,
            ``"silhouettes.npz"``).
        joints3d: ``(N, J, 3)`` metres.
        joints2d: ``(N, J, 2)`` pixels.
        valid: ``(N,)`` bool, frames with a prediction (joint metrics skip the others).
        has_params: ``motion.npz`` holds ``params``.
        frame: ``motion.npz``'s ``frame`` (``"camera"`` or ``"body"``), if given.
        vertices: ``(N, V, 3)`` metres when every frame has the same topology,
            else a list of ``N`` arrays ``(V_i, 3)``.
        faces: ``(F, 3)`` faces shared by every frame (None when they differ).
        masks: ``(N, H, W)`` bool silhouettes.
    """

    path: Path
    frames: dict[str, int] = field(default_factory=dict)
    joints3d: np.ndarray | None = None
    joints2d: np.ndarray | None = None
    valid: np.ndarray | None = None
    has_params: bool = False
    frame: str | None = None
    vertices: np.ndarray | list[np.ndarray] | None = None
    faces: np.ndarray | None = None
    masks: np.ndarray | None = None

    def found(self) -> list[str]:
        """Names of the data it holds, for messages (e.g. ``["joints3d", "masks"]``)."""
        names = [n for n in ("joints3d", "joints2d", "vertices", "masks")
                 if getattr(self, n) is not None]
        return (["params"] if self.has_params else []) + names


@dataclass
class GroundTruth:
    """The ground truth of a sequence (``gt.npz``); any array may be absent.

    Attributes:
        path: The ``gt.npz`` file.
        num_frames: ``N``.
        joints3d: ``(N, J, 3)`` metres, camera frame.
        joints2d: ``(N, J, 2)`` pixels.
        vertices: ``(N, V, 3)`` metres.
        faces: ``(F, 3)``.
        masks: ``(N, H, W)`` bool.
    """

    path: Path
    num_frames: int
    joints3d: np.ndarray | None = None
    joints2d: np.ndarray | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    masks: np.ndarray | None = None

    def found(self) -> list[str]:
        """Names of the arrays it holds, for messages."""
        return [n for n in ("joints3d", "joints2d", "vertices", "masks")
                if getattr(self, n) is not None]


@dataclass
class EvalReport:
    """Scores of one sequence.

    Attributes:
        num_frames: ``N``.
        per_frame: Metric name to ``(N,)`` float64 values, NaN where undefined
            (invalid frames; the first and last frame of ``accel_error`` and
            ``jitter``, whose value at frame ``i`` uses frames ``i - 1 .. i + 1``).
        per_joint: Metric name to ``(J,)`` means over the scored frames.
        settings: Options and inputs (JSON-serialisable).
        warnings: Remarks on the inputs (e.g. a body-frame prediction).
    """

    num_frames: int
    per_frame: dict[str, np.ndarray]
    per_joint: dict[str, np.ndarray]
    settings: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def summary(self) -> dict[str, dict[str, Any]]:
        """Metric name to ``{"mean", "median", "unit", "count"}`` over the defined frames."""
        out: dict[str, dict[str, Any]] = {}
        for name, values in self.per_frame.items():
            ok = values[np.isfinite(values)]
            out[name] = {
                "mean": float(ok.mean()) if len(ok) else math.nan,
                "median": float(np.median(ok)) if len(ok) else math.nan,
                "unit": METRIC_UNITS[name],
                "count": len(ok),
            }
        return out

    def to_dict(self) -> dict[str, Any]:
        """The JSON layout of docs/formats.md, NaN as None."""
        return _nan_to_none({
            "num_frames": self.num_frames,
            "metrics": self.summary,
            "per_frame": {k: v.tolist() for k, v in self.per_frame.items()},
            "per_joint": {k: dict(zip(JOINT_NAMES, v.tolist(), strict=True))
                          for k, v in self.per_joint.items()},
            "settings": self.settings,
            "warnings": list(self.warnings),
        })

    def to_json(self, indent: int | None = 2) -> str:
        """The report as strict JSON (NaN written as ``null``)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"

    def save_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_json` to ``path`` atomically and return the path."""
        target = Path(path)
        atomic_write_text(target, self.to_json())
        return target

    def format_table(self) -> str:
        """A text table: metric, unit, mean, median, count (frames)."""
        rows = [f"{'metric':<12} {'unit':<11} {'mean':>10} {'median':>10} {'count':>6}"]
        for name, s in self.summary.items():
            rows.append(f"{name:<12} {s['unit']:<11} {_fmt(s['mean']):>10} "
                        f"{_fmt(s['median']):>10} {s['count']:>6}")
        return "\n".join(rows)


def _fmt(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.3f}"


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    return obj


# ---------------------------------------------------------------- loading


def _read_npz(path: Path, label: str) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # numpy raises many types on a corrupt or foreign file
        raise InputFileError(f"{label} {path}: cannot read as an .npz file ({one_line(exc)}); "
                             "pass a file written by torchcap") from None


def _float_array(data: dict[str, np.ndarray], key: str, label: str,
                 shape: tuple[int | None, ...], expected: str) -> np.ndarray:
    a = data[key]
    ok = a.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, a.shape,
                                                                       strict=True))
    if not ok or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise InputFileError(f"{label}: {key} has shape {a.shape} {a.dtype}, expected {expected} "
                             "numbers; see docs/formats.md")
    return a.astype(np.float64)


def _check_finite(a: np.ndarray, key: str, label: str, frames: np.ndarray | None = None) -> None:
    bad = nonfinite_frames(a)
    if frames is not None:
        bad &= frames
    if bad.any():
        raise InputFileError(f"{label}: {key} holds NaN or infinite values (first at frame "
                             f"{int(np.argmax(bad))}); mark such frames valid=False or fix the "
                             "upstream stage")


def _check_joint_names(data: dict[str, np.ndarray], label: str) -> None:
    if "joint_names" in data and tuple(str(s) for s in data["joint_names"]) != JOINT_NAMES:
        raise InputFileError(f"{label}: joint_names differ from torchcap's 16-joint order "
                             f"({', '.join(JOINT_NAMES[:3])}, ...); reorder the joints")


def _read_joints(data: dict[str, np.ndarray], label: str) -> dict[str, np.ndarray]:
    out = {}
    for key, dim in (("joints3d", 3), ("joints2d", 2)):
        if key in data:
            out[key] = _float_array(data, key, label, (None, NUM_JOINTS, dim),
                                    f"(N, {NUM_JOINTS}, {dim})")
    return out


def _read_faces(data: dict[str, np.ndarray], label: str, num_vertices: int) -> np.ndarray:
    if "faces" not in data:
        raise InputFileError(f"{label}: missing key 'faces' (needed with 'vertices'); "
                             "see docs/formats.md")
    f = data["faces"]
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InputFileError(f"{label}: faces has shape {f.shape} {f.dtype}, expected (F, 3) "
                             "integers")
    if len(f) and (int(f.min()) < 0 or int(f.max()) >= num_vertices):
        raise InputFileError(f"{label}: faces index vertices outside [0, {num_vertices})")
    return f.astype(np.int64)


def _read_surface(data: dict[str, np.ndarray], label: str) -> tuple[np.ndarray, np.ndarray]:
    if "vertices" not in data:
        raise InputFileError(f"{label}: missing key 'vertices'; expected vertices (N, V, 3) and "
                             "faces (F, 3) as in docs/formats.md")
    v = _float_array(data, "vertices", label, (None, None, 3), "(N, V, 3)")
    return v, _read_faces(data, label, v.shape[1])


def _load_motion(pred: Prediction, path: Path, name: str) -> None:
    label = f"pred {name}"
    data = _read_npz(path, "pred")
    if not any(k in data for k in ("params", "joints3d", "joints2d")):
        keys = ", ".join(sorted(data)) or "none"
        raise InputFileError(f"{label}: missing key 'joints3d' (it has none of params, joints3d, "
                             f"joints2d; keys: {keys})")
    _check_joint_names(data, label)
    joints = _read_joints(data, label)
    counts = {len(a) for a in joints.values()}
    if "params" in data:
        params = data["params"]
        if params.ndim != 2:
            raise InputFileError(f"{label}: params has shape {params.shape}, expected (N, 33)")
        counts.add(len(params))
    n = counts.pop()
    if counts:
        raise InputFileError(f"{label}: params, joints3d and joints2d disagree on the frame "
                             "count; rewrite the file")
    valid = np.ones(n, dtype=bool)
    if "valid" in data:
        if data["valid"].shape != (n,):
            raise InputFileError(f"{label}: valid has shape {data['valid'].shape}, expected "
                                 f"({n},)")
        valid = data["valid"].astype(bool)
    for key, a in joints.items():
        _check_finite(a, key, label, valid)
        a[~valid] = 0.0  # never scored; keeps NaN out of the batched alignment
    pred.frames[name] = n
    pred.joints3d, pred.joints2d = joints.get("joints3d"), joints.get("joints2d")
    pred.valid = valid
    pred.has_params = "params" in data
    pred.frame = str(data["frame"]) if "frame" in data else None
    if pred.has_params:
        _pose_template(pred, path, data, label)


def _pose_template(pred: Prediction, motion: Path, data: dict[str, np.ndarray],
                   label: str) -> None:
    """The surface (and joints) of ``params`` on the template ``motion.npz`` refers to.

    ``torchcap fit`` writes that template beside ``motion.npz`` (``template.npz``,
    named by its ``template`` entry). Missing joints come from its skeleton, and the
    posed mesh is the surface when the folder has no ``surface.npz`` or ``meshes/``
    (those take its place in :func:`load_prediction`).
    """
    name = str(data["template"]) if "template" in data else TEMPLATE
    path = motion.parent / name
    if Path(name).name != name or not path.is_file():
        return
    from torchcap.rig.template import Template

    try:
        template = Template.load_npz(path)
    except (OSError, ValueError, KeyError) as exc:
        raise InputFileError(f"pred {path}: not a torchcap template ({one_line(exc)}); "
                             "write it again with torchcap fit") from None
    params = _float_array(data, "params", label, (None, template.skeleton.num_params), "(N, 33)")
    _check_finite(params, "params", label, pred.valid)
    p = torch.as_tensor(params, dtype=torch.float64)
    if pred.valid is not None:
        p[torch.as_tensor(~pred.valid)] = 0.0  # never scored (no detection there)
    with torch.no_grad():
        template = template.double()
        vertices = template.pose(p).numpy()
        joints = template.skeleton(p).joints.numpy()
    if pred.joints3d is None:
        pred.joints3d = joints
    pred.vertices, pred.faces = vertices, template.faces.numpy()
    pred.frames[name] = len(params)


def _mesh_frame(folder: Path) -> np.ndarray | None:
    """The ``world_from_camera`` of a ``fit`` mesh sequence (its ``world.json``), or ``None``."""
    info = folder / "world.json"
    if not info.is_file():
        return None
    try:
        data = json.loads(info.read_text(encoding="utf-8"))
        matrix = np.asarray(data["world_from_camera"], dtype=np.float64).reshape(4, 4)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputFileError(f"pred {info}: not a mesh sequence's world.json ({exc})") from None
    if data.get("frame") != "world" or not np.isfinite(matrix).all():
        raise InputFileError(f"pred {info}: frame must be 'world' with a finite "
                             "world_from_camera")
    return matrix


def _load_meshes(pred: Prediction, folder: Path, name: str) -> None:
    # One file per frame; load_mesh rejects non-finite vertices, naming the frame's file.
    meshes = [load_mesh(f) for f in sorted(folder.glob("frame_*.ply"))]
    world = _mesh_frame(folder)
    if world is not None:  # fit's meshes/ are in the world frame: back to the camera's
        rot, shift = world[:3, :3], world[:3, 3]
        meshes = [(((v - shift) @ rot).astype(v.dtype), f) for v, f in meshes]
    faces0 = meshes[0][1]
    same = all(v.shape == meshes[0][0].shape and np.array_equal(f, faces0) for v, f in meshes)
    pred.vertices = np.stack([v for v, _ in meshes]) if same else [v for v, _ in meshes]
    pred.faces = faces0 if same else None
    pred.frames[name] = len(meshes)


def load_prediction(path: str | os.PathLike[str]) -> Prediction:
    """Read a predicted sequence: a folder of ``torchcap fit`` outputs or a ``motion.npz``.

    In a folder: ``motion.npz``, ``surface.npz`` (preferred) or ``meshes/frame_*.ply``,
    and ``silhouettes.npz``, each optional but at least one present. Beside a
    ``motion.npz`` with ``params``, the template it refers to (``template.npz``)
    gives the surface (the template posed) when there is no ``surface.npz`` or
    ``meshes/``, and the joints when ``motion.npz`` has no ``joints3d``.

    Args:
        path: The folder, or a ``motion.npz`` file.

    Returns:
        The prediction, with invalid frames' joints zeroed.

    Raises:
        InputFileError: If the path is missing, holds none of the files, or a file
            lacks keys, has wrong shapes or non-finite values.
    """
    p = Path(path)
    pred = Prediction(path=p)
    if p.is_file():
        if p.suffix.lower() != ".npz":
            raise InputFileError(f"pred {p}: not a folder or an .npz file; pass the output "
                                 "folder of torchcap fit or its motion.npz")
        _load_motion(pred, p, p.name)
        return pred
    if not p.is_dir():
        raise InputFileError(f"pred {p}: no such file or folder; pass the output folder of "
                             "torchcap fit")
    meshes = p / MESHES
    has_meshes = meshes.is_dir() and any(meshes.glob("frame_*.ply"))
    if not any((p / n).is_file() for n in (MOTION, SURFACE, SILHOUETTES)) and not has_meshes:
        raise InputFileError(f"pred {p} holds none of {MOTION}, {SURFACE}, {MESHES}/frame_*.ply, "
                             f"{SILHOUETTES}; pass the output folder of torchcap fit")
    if (p / MOTION).is_file():
        _load_motion(pred, p / MOTION, MOTION)
    if (p / SURFACE).is_file() or has_meshes:  # the fitted surface replaces the posed template
        for name in [n for n in pred.frames if n != MOTION]:
            del pred.frames[name]
        pred.vertices, pred.faces = None, None
    if (p / SURFACE).is_file():
        label = f"pred {SURFACE}"
        v, f = _read_surface(_read_npz(p / SURFACE, "pred"), label)
        _check_finite(v, "vertices", label)
        pred.vertices, pred.faces, pred.frames[SURFACE] = v, f, len(v)
    elif has_meshes:
        _load_meshes(pred, meshes, f"{MESHES}/")
    if (p / SILHOUETTES).is_file():
        label = f"pred {SILHOUETTES}"
        pred.masks = unpack_masks(_read_npz(p / SILHOUETTES, "pred"), where=label)
        pred.frames[SILHOUETTES] = len(pred.masks)
    return pred


def load_ground_truth(path: str | os.PathLike[str]) -> GroundTruth:
    """Read the ground truth of a synthetic sequence (``gt.npz`` of ``torchcap synth``).

    Args:
        path: The folder holding ``gt.npz``, or the ``.npz`` file itself.

    Returns:
        The ground truth.

    Raises:
        InputFileError: If the file is missing, holds none of joints3d, joints2d,
            vertices, masks, or has wrong shapes or non-finite values.
    """
    p = Path(path)
    if p.is_dir():
        if not (p / GT).is_file():
            raise InputFileError(f"gt {p} has no {GT}; pass the folder torchcap synth wrote "
                                 "(or its gt.npz file)")
        p = p / GT
    elif not p.is_file():
        raise InputFileError(f"gt {p}: no such file or folder; pass the folder torchcap synth "
                             "wrote (or its gt.npz file)")
    label = f"gt {p.name}"
    data = _read_npz(p, "gt")
    if not any(k in data for k in ("joints3d", "joints2d", "vertices", "masks")):
        keys = ", ".join(sorted(data)) or "none"
        raise InputFileError(f"{label}: missing key 'joints3d' (it has none of joints3d, "
                             f"joints2d, vertices, masks; keys: {keys})")
    _check_joint_names(data, label)
    arrays: dict[str, Any] = dict(_read_joints(data, label))
    if "vertices" in data:
        arrays["vertices"], arrays["faces"] = _read_surface(data, label)
    if "masks" in data:
        arrays["masks"] = unpack_masks(data, where=label)
    counts = {k: len(v) for k, v in arrays.items() if k != "faces"}
    if len(set(counts.values())) > 1:
        raise InputFileError(f"{label}: its arrays disagree on the frame count ("
                             + ", ".join(f"{k} {n}" for k, n in counts.items()) + ")")
    for key in ("joints3d", "joints2d", "vertices"):
        if key in arrays:
            _check_finite(arrays[key], key, label)
    return GroundTruth(path=p, num_frames=next(iter(counts.values())), **arrays)


# ---------------------------------------------------------------- scoring


def _check_frame_counts(pred: Prediction, gt: GroundTruth) -> None:
    for name, n in pred.frames.items():
        if n != gt.num_frames:
            raise InputFileError(f"pred {name} has {n} frames but gt {gt.path.name} has "
                                 f"{gt.num_frames}; score a prediction of the same sequence")


def _masked(values: torch.Tensor, valid: np.ndarray) -> np.ndarray:
    out = values.detach().cpu().numpy().astype(np.float64)
    out[~valid] = np.nan
    return out


def _joint_mean(per_joint: np.ndarray, valid: np.ndarray) -> np.ndarray:
    if not valid.any():
        return np.full(per_joint.shape[1], np.nan)
    return per_joint[valid].mean(axis=0)


def _joints3d_metrics(p: np.ndarray, g: np.ndarray, valid: np.ndarray,
                      per_frame: dict[str, np.ndarray], per_joint: dict[str, np.ndarray]) -> None:
    n, j = p.shape[:2]
    pt, gtt = torch.from_numpy(p), torch.from_numpy(g)
    # Joint k of the per-joint breakdown: the frame metric with a one-hot joint mask.
    pe, ge, eye = pt[:, None].expand(n, j, j, 3), gtt[:, None].expand(n, j, j, 3), torch.eye(j)
    fns: tuple[tuple[str, Callable[..., torch.Tensor]], ...] = (
        ("mpjpe", mpjpe), ("rr_mpjpe", root_relative_mpjpe), ("pa_mpjpe", pa_mpjpe))
    for name, fn in fns:
        per_frame[name] = _masked(_MM * fn(pt, gtt), valid)
        per_joint[name] = _joint_mean(_MM * fn(pe, ge, mask=eye.double()).numpy(), valid)
    if n >= 3:
        inner = valid[:-2] & valid[1:-1] & valid[2:]  # all three frames of the difference
        for name, values in (("accel_error", acceleration_error(pt, gtt)),
                             ("jitter", jitter(pt))):
            out = np.full(n, np.nan)
            out[1:-1] = np.where(inner, _MM * values.numpy(), np.nan)
            per_frame[name] = out


def _joints2d_metrics(p: np.ndarray, g: np.ndarray, valid: np.ndarray, pck_px: float,
                      per_frame: dict[str, np.ndarray], per_joint: dict[str, np.ndarray]) -> None:
    pt, gtt = torch.from_numpy(p), torch.from_numpy(g)
    err = joint_errors_2d(pt, gtt).numpy()  # (N, J)
    per_frame["err2d"] = np.where(valid, err.mean(axis=1), np.nan)
    per_frame["pck"] = _masked(pck(pt, gtt, pck_px), valid)
    per_joint["err2d"] = _joint_mean(err, valid)


def _iou(p: np.ndarray, g: np.ndarray, pred_name: str, gt_name: str) -> np.ndarray:
    if p.shape[1:] != g.shape[1:]:
        raise InputFileError(f"pred {pred_name} masks are {p.shape[2]}x{p.shape[1]} pixels but gt "
                             f"{gt_name} masks are {g.shape[2]}x{g.shape[1]}; write the "
                             "silhouettes at the video's size")
    return mask_iou(p, g)


def _surface_metric(pv: np.ndarray | list[np.ndarray], pf: np.ndarray | None, gv: np.ndarray,
                    gf: np.ndarray | None) -> tuple[str, np.ndarray]:
    if (isinstance(pv, np.ndarray) and pv.shape == gv.shape and pf is not None
            and gf is not None and np.array_equal(pf, gf)):
        return "v2v", _MM * vertex_errors(torch.from_numpy(pv), torch.from_numpy(gv)).numpy()
    # Different topology: one KD-tree query per frame (chamfer_distance is per point set).
    values = [float(chamfer_distance(torch.from_numpy(np.asarray(a)), torch.from_numpy(b)))
              for a, b in zip(pv, gv, strict=True)]
    return "chamfer", _MM * np.asarray(values, dtype=np.float64)


def _nothing_to_score(pred: Prediction, gt: GroundTruth) -> InputFileError:
    files = ", ".join(pred.frames) or "nothing"
    return InputFileError(
        f"nothing to score: pred {pred.path} has {', '.join(pred.found()) or 'no data'} "
        f"(from {files}) but gt {gt.path.name} has {', '.join(gt.found()) or 'no data'}; both "
        "sides need joints3d, joints2d, vertices or masks ('params' alone cannot be scored)")


def evaluate(pred: Prediction, gt: GroundTruth, pck_px: float = 10.0) -> EvalReport:
    """Score ``pred`` against ``gt`` with every metric both sides have data for.

    ``mpjpe``, ``rr_mpjpe`` (root: pelvis), ``pa_mpjpe``, ``accel_error`` and
    ``jitter`` (of the prediction) from ``joints3d``; ``err2d`` and ``pck`` from
    ``joints2d``; ``iou`` from the silhouettes; ``v2v`` from the vertices when
    the topology (vertex count and faces) matches the ground truth, else
    ``chamfer``. Frames with ``valid`` False are left out of the joint metrics.

    Args:
        pred: From :func:`load_prediction`.
        gt: From :func:`load_ground_truth`.
        pck_px: PCK threshold in pixels.

    Returns:
        The report.

    Raises:
        ConfigError: If ``pck_px`` is not a positive number.
        InputFileError: If the frame counts or mask sizes differ, or nothing can
            be scored.
    """
    if not (math.isfinite(pck_px) and pck_px > 0):
        raise ConfigError(f"the PCK threshold must be a positive number of pixels, got "
                             f"{pck_px}")
    _check_frame_counts(pred, gt)
    n = gt.num_frames
    valid = pred.valid if pred.valid is not None else np.ones(n, dtype=bool)
    per_frame: dict[str, np.ndarray] = {}
    per_joint: dict[str, np.ndarray] = {}
    settings: dict[str, Any] = {
        "pck_px": float(pck_px), "root_joint": JOINT_NAMES[ROOT_JOINT],
        "pred": str(pred.path), "gt": str(gt.path), "pred_files": list(pred.frames),
        "valid_frames": int(valid.sum()), "pred_frame": pred.frame, "torchcap": __version__,
    }
    warnings: list[str] = []
    if pred.joints3d is not None and gt.joints3d is not None:
        _joints3d_metrics(pred.joints3d, gt.joints3d, valid, per_frame, per_joint)
        if pred.frame == "body":
            warnings.append(f"pred {MOTION} holds body-frame joints (frame='body'); mpjpe and "
                            "rr_mpjpe compare them with the camera-frame ground truth as is")
    if pred.joints2d is not None and gt.joints2d is not None:
        _joints2d_metrics(pred.joints2d, gt.joints2d, valid, pck_px, per_frame, per_joint)
    if pred.masks is not None and gt.masks is not None:
        per_frame["iou"] = _iou(pred.masks, gt.masks, SILHOUETTES, gt.path.name)
    if pred.vertices is not None and gt.vertices is not None:
        name, values = _surface_metric(pred.vertices, pred.faces, gt.vertices, gt.faces)
        per_frame[name] = values
        settings["surface_metric"] = name
    if not per_frame:
        raise _nothing_to_score(pred, gt)
    per_frame = {k: per_frame[k] for k in METRIC_UNITS if k in per_frame}
    per_joint = {k: per_joint[k] for k in PER_JOINT_METRICS if k in per_joint}
    return EvalReport(num_frames=n, per_frame=per_frame, per_joint=per_joint,
                      settings=settings, warnings=warnings)
