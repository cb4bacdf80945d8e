"""Mapping files: detector keypoints to torchcap's 16 joints as weighted combinations.

A mapping file (schema ``torchcap-detector-mapping`` version 1; the default is
``configs/detectors/blazepose_to_torchcap.yaml``) holds a ``joints:`` table in
the joint-source forms of the rig mapping files (:mod:`torchcap.io._rigmap`)::

    pelvis: {mid: [left_hip, right_hip]}                      # mean of two keypoints
    spine: {weighted: {left_hip: 0.24, right_hip: 0.24,
                       left_shoulder: 0.26, right_shoulder: 0.26}}
    left_knee: left_knee                                      # one keypoint

and ``confidence: min | mean``: how a joint's confidence follows from those of
its keypoints (the minimum, or the weighted mean). The same weights combine 2D
pixels and 3D metres.

Example:
    >>> import numpy as np
    >>> from torchcap.detect.spec import load_spec
    >>> spec = load_spec()
    >>> m = load_mapping(spec.mapping, spec.keypoints)
    >>> m.weights.shape, float(m.weights[0].sum())
    ((16, 33), 1.0)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torchcap.detect import _yaml as y
from torchcap.errors import ConfigError, RigError, ShapeError
from torchcap.io._rigmap import joint_table, parse_joint_source, parse_joint_sources, read_yaml
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

MAPPING_FORMAT = "torchcap-detector-mapping"
MAPPING_VERSION = 1
CONFIDENCE_RULES = ("min", "mean")
ROOT_JOINT = "pelvis"


@dataclass(frozen=True)
class JointMapping:
    """Weights from ``K`` detector keypoints to the 16 joints.

    Attributes:
        weights: ``(16, K)``, each row non-negative and summing to 1.
        confidence: ``"min"`` or ``"mean"``.
        keypoints: The detector's keypoint names, length ``K``.
        model_joints: ``(16, 16)``: where each of the detector's joints sits in
            terms of torchcap's own skeleton joints (rows non-negative, summing
            to 1; identity when ``None``). BlazePose's "pelvis" is the middle of
            its hips, lower than torchcap's pelvis joint: the fitting stages
            compare each detection with this combination of the skeleton's joints.
    """

    weights: np.ndarray
    confidence: str
    keypoints: tuple[str, ...]
    model_joints: np.ndarray | None = None

    def positions(self, points: np.ndarray) -> np.ndarray:
        """Combine keypoint positions into joint positions.

        Args:
            points: ``(..., K, D)`` positions (pixels or metres); NaN stays NaN.

        Returns:
            ``(..., 16, D)`` joint positions.

        Raises:
            ShapeError: If the keypoint axis is not ``K``.
        """
        k = self.weights.shape[1]
        if points.ndim < 2 or points.shape[-2] != k:
            raise ShapeError(f"points must have shape (..., {k}, D), got {points.shape}")
        return np.einsum("jk,...kd->...jd", self.weights, points)

    def confidences(self, conf: np.ndarray) -> np.ndarray:
        """Combine keypoint confidences into joint confidences.

        Args:
            conf: ``(..., K)`` confidences in ``[0, 1]``.

        Returns:
            ``(..., 16)`` confidences: the minimum (``"min"``) or the weighted mean
            (``"mean"``) over each joint's keypoints.

        Raises:
            ShapeError: If the last axis is not ``K``.
        """
        k = self.weights.shape[1]
        if conf.ndim < 1 or conf.shape[-1] != k:
            raise ShapeError(f"conf must have shape (..., {k}), got {conf.shape}")
        if self.confidence == "mean":
            return np.einsum("jk,...k->...j", self.weights, conf)
        used = self.weights > 0
        big = np.where(used, conf[..., None, :], np.inf)
        return big.min(axis=-1)

    def root_relative(self, points3d: np.ndarray) -> np.ndarray:
        """Joint positions relative to the pelvis (pelvis exactly at the origin).

        Args:
            points3d: ``(..., K, 3)`` keypoint positions in metres.

        Returns:
            ``(..., 16, 3)`` joints in metres, the pelvis at the origin.
        """
        joints = self.positions(points3d)
        root = JOINT_INDEX[ROOT_JOINT]
        return joints - joints[..., root : root + 1, :]


def load_mapping(path: str | os.PathLike[str], keypoints: tuple[str, ...]) -> JointMapping:
    """Read a mapping file for a detector with the given keypoint names.

    Args:
        path: The YAML mapping file.
        keypoints: The detector's keypoint names (from its spec).

    Returns:
        The :class:`JointMapping`.

    Raises:
        InputFileError: If the file is missing or not YAML.
        RigError: If a joint is missing, unknown or refers to an unknown keypoint.
        ConfigError: On unknown keys or a bad confidence rule.
    """
    p = Path(path)
    data: dict[str, Any] = read_yaml(p, "detector mapping file")
    where = str(p)
    y.check_keys(data, ("format", "version", "keypoints", "confidence", "joints",
                        "model_joints"), where)
    if data.get("format") != MAPPING_FORMAT or data.get("version") != MAPPING_VERSION:
        raise ConfigError(f"{where}: expected 'format: {MAPPING_FORMAT}' and 'version: "
                          f"{MAPPING_VERSION}', got {data.get('format')!r} {data.get('version')!r}")
    rule = y.choice(data.get("confidence", "min"), CONFIDENCE_RULES, f"{where}: confidence")
    sources = parse_joint_sources(data.get("joints"), where)
    index = {name: i for i, name in enumerate(keypoints)}
    weights = np.zeros((NUM_JOINTS, len(keypoints)))
    for j, joint in enumerate(JOINT_NAMES):
        src = sources[joint]
        if any(src.offset):
            raise RigError(f"{where}: joint {joint!r}: offsets are not supported in detector "
                           "mappings (pixels and metres would need different ones)")
        for name, w in zip(src.names, src.weights, strict=True):
            if name not in index:
                raise RigError(f"{where}: joint {joint!r} refers to unknown keypoint {name!r}; "
                               f"the detector has: {', '.join(keypoints)}")
            weights[j, index[name]] += w
    weights.setflags(write=False)
    model = _model_joints(data.get("model_joints"), where)
    return JointMapping(weights=weights, confidence=rule, keypoints=tuple(keypoints),
                        model_joints=model)


def _model_joints(table: object, where: str) -> np.ndarray | None:
    """The ``model_joints`` section: joint sources over torchcap's own joints (partial)."""
    if table is None:
        return None
    rows = joint_table(table, where, section="model_joints", require_all=False)
    out = np.eye(NUM_JOINTS)
    for joint, spec in rows.items():
        src = parse_joint_source(spec, where, joint)
        if any(src.offset):
            raise RigError(f"{where}: model_joints {joint!r}: offsets are not supported")
        row = np.zeros(NUM_JOINTS)
        for name, w in zip(src.names, src.weights, strict=True):
            if name not in JOINT_INDEX:
                raise RigError(f"{where}: model_joints {joint!r} refers to {name!r}, not a "
                               f"torchcap joint; valid joints: {', '.join(JOINT_NAMES)}")
            row[JOINT_INDEX[name]] += w
        out[JOINT_INDEX[joint]] = row
    out.setflags(write=False)
    return out
