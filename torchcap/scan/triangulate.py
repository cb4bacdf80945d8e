"""The actor's joints in 3D from their 2D detections in calibrated views (RANSAC + DLT).

For each joint, :func:`triangulate_joints` draws pairs of views, triangulates the
joint from the pair by the direct linear transform (:func:`triangulate_dlt`),
counts the views whose detection reprojects within ``threshold_px``, keeps the
pair with the most such inliers (smallest error on ties) and triangulates again
from all its inliers. Detections below ``min_confidence`` take no part.

Example:
    >>> import numpy as np
    >>> K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    >>> R = np.stack([np.eye(3)] * 2)
    >>> t = np.array([[0.0, 0, 4], [-1.0, 0, 4]])
    >>> x = np.array([0.2, -0.1, 0.5])
    >>> uv = np.stack([project(K, R[i], t[i], x[None])[0] for i in range(2)])
    >>> np.allclose(triangulate_dlt(K, R, t, uv), x)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchcap.errors import ShapeError


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixels ``(P, 2)`` of world points ``(P, 3)`` in one view (``p_cam = R p + t``)."""
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3]


def triangulate_dlt(K: np.ndarray, R: np.ndarray, t: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """One point from its pixels ``uv (V, 2)`` in ``V >= 2`` views ``R (V, 3, 3)``, ``t (V, 3)``."""
    rows = []
    for i in range(len(uv)):
        p = K @ np.concatenate([R[i], t[i][:, None]], axis=1)
        rows.append(uv[i, 0] * p[2] - p[0])
        rows.append(uv[i, 1] * p[2] - p[1])
    a = np.asarray(rows)
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    _, _, vt = np.linalg.svd(a)
    h = vt[-1]
    return h[:3] / h[3] if abs(h[3]) > 1e-12 else np.full(3, np.nan)


@dataclass(frozen=True)
class Triangulated:
    """Joints triangulated from the views.

    Attributes:
        joints: ``(J, 3)`` world positions (NaN where a joint has fewer than 2 inliers).
        inliers: ``(J, V)`` bool, the views each joint was triangulated from.
        error_px: ``(J,)`` mean reprojection error over the inliers, pixels.
    """

    joints: np.ndarray
    inliers: np.ndarray
    error_px: np.ndarray


def triangulate_joints(joints2d: np.ndarray, confidence: np.ndarray, K: np.ndarray,
                       R: np.ndarray, t: np.ndarray, *, threshold_px: float = 8.0,
                       min_confidence: float = 0.5, iterations: int = 200,
                       seed: int = 0) -> Triangulated:
    """RANSAC triangulation of each joint (module doc).

    Args:
        joints2d: ``(V, J, 2)`` detected pixels per view.
        confidence: ``(V, J)`` detection confidences.
        K: ``(3, 3)`` shared intrinsics.
        R: ``(V, 3, 3)`` world-to-camera rotations.
        t: ``(V, 3)`` translations.
        threshold_px: Reprojection error of an inlier, pixels.
        min_confidence: Detections below this are left out.
        iterations: Pairs drawn per joint (all pairs when there are fewer).
        seed: Random seed of the draws.

    Returns:
        The :class:`Triangulated` joints.

    Raises:
        ShapeError: If the shapes disagree or a camera is not finite.
    """
    uv_all = np.asarray(joints2d, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    v, j = uv_all.shape[:2]
    if (uv_all.shape != (v, j, 2) or conf.shape != (v, j) or R.shape != (v, 3, 3)
            or t.shape != (v, 3) or K.shape != (3, 3)):
        raise ShapeError(f"joints2d {uv_all.shape}, confidence {conf.shape}, R {R.shape}, "
                         f"t {t.shape} and K {K.shape} do not agree")
    if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(K).all()):
        raise ShapeError("the cameras hold NaN or inf")
    rng = np.random.default_rng(seed)
    joints = np.full((j, 3), np.nan)
    inliers = np.zeros((j, v), dtype=bool)
    errors = np.full(j, np.nan)
    for k in range(j):
        ok = np.flatnonzero((conf[:, k] >= min_confidence) & np.isfinite(uv_all[:, k]).all(1))
        if len(ok) < 2:
            continue
        all_pairs = [(a, b) for ai, a in enumerate(ok) for b in ok[ai + 1:]]
        if len(all_pairs) > iterations:
            pick = rng.choice(len(all_pairs), size=iterations, replace=False)
            pairs = [all_pairs[p] for p in pick]
        else:
            pairs = all_pairs
        best: tuple[int, float, np.ndarray] | None = None
        for a, b in pairs:
            x = triangulate_dlt(K, R[[a, b]], t[[a, b]], uv_all[[a, b], k])
            if not np.isfinite(x).all():
                continue
            err = _errors(K, R[ok], t[ok], x, uv_all[ok, k])
            good = err < threshold_px
            score = (int(good.sum()), -float(err[good].mean()) if good.any() else 0.0)
            if best is None or score > (best[0], best[1]):
                best = (score[0], score[1], good)
        if best is None or best[0] < 2:
            continue
        views = ok[best[2]]
        x = triangulate_dlt(K, R[views], t[views], uv_all[views, k])
        err = _errors(K, R[views], t[views], x, uv_all[views, k])
        joints[k], errors[k] = x, float(err.mean())
        inliers[k, views] = True
    return Triangulated(joints, inliers, errors)


def _errors(K: np.ndarray, R: np.ndarray, t: np.ndarray, x: np.ndarray, uv: np.ndarray
            ) -> np.ndarray:
    cam = np.einsum("vij,j->vi", R, x) + t
    proj = cam @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = proj[:, :2] / proj[:, 2:3]
    err = np.linalg.norm(pix - uv, axis=1)
    return np.where(cam[:, 2] > 0, err, np.inf)


__all__ = ["Triangulated", "project", "triangulate_dlt", "triangulate_joints"]
