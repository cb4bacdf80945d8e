"""Accuracy metrics, batch-first over any leading dimensions.

Units follow the inputs: joints in metres give errors in metres (multiply by
1000 for the usual mm). Per-joint errors are Euclidean distances; "mean per
joint" averages them over the joint axis.

Shapes: ``...`` leading dims (e.g. frames), ``J`` joints, ``V`` vertices,
``H, W`` image size.

Example:
    >>> import torch
    >>> gt = torch.randn(5, 16, 3, dtype=torch.float64)
    >>> pred = 2.0 * gt + 1.0
    >>> float(pa_mpjpe(pred, gt).max()) < 1e-9
    True
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from torchcap._checks import check_last_dims
from torchcap.errors import ShapeError

_TINY = 1e-12  # guards divisions by a zero norm (all points coincide)


def _pair(pred: torch.Tensor, gt: torch.Tensor, dim: int, name: str) -> None:
    check_last_dims(pred, (dim,), f"{name} pred")
    if pred.shape != gt.shape:
        raise ShapeError(
            f"{name}: pred and gt shapes differ: {tuple(pred.shape)} vs {tuple(gt.shape)}"
        )


def _masked_mean(err: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return err.mean(-1)
    m = torch.as_tensor(mask, device=err.device).to(err.dtype).expand_as(err)
    return (err * m).sum(-1) / m.sum(-1).clamp_min(1.0)


def mpjpe(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean per-joint position error in camera space.

    Args:
        pred: Predicted joints, shape ``(..., J, 3)``.
        gt: Ground-truth joints, shape ``(..., J, 3)``.
        mask: Optional ``(..., J)`` weights (1 = use the joint).

    Returns:
        Errors, shape ``(...)``.
    """
    _pair(pred, gt, 3, "mpjpe")
    return _masked_mean((pred - gt).norm(dim=-1), mask)


def root_relative_mpjpe(
    pred: torch.Tensor, gt: torch.Tensor, root: int = 0, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """MPJPE after subtracting each skeleton's root joint (pelvis by default).

    Args:
        pred: ``(..., J, 3)``.
        gt: ``(..., J, 3)``.
        root: Index of the root joint.
        mask: Optional ``(..., J)`` weights.

    Returns:
        Errors, shape ``(...)``.
    """
    _pair(pred, gt, 3, "root_relative_mpjpe")
    return mpjpe(pred - pred[..., root : root + 1, :], gt - gt[..., root : root + 1, :], mask)


def scale_align(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Scale ``pred`` by the least-squares factor onto ``gt`` (both centred already).

    Args:
        pred: ``(..., J, 3)``, e.g. root-relative joints.
        gt: ``(..., J, 3)``.

    Returns:
        ``s * pred`` with ``s = <pred, gt> / <pred, pred>``, shape ``(..., J, 3)``.
    """
    _pair(pred, gt, 3, "scale_align")
    s = (pred * gt).sum((-1, -2)) / (pred * pred).sum((-1, -2)).clamp_min(_TINY)
    return s[..., None, None] * pred


def procrustes_align(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Align ``pred`` to ``gt`` by the best similarity transform (Umeyama, no reflection).

    Args:
        pred: ``(..., J, 3)``.
        gt: ``(..., J, 3)``.

    Returns:
        ``s R pred + t`` minimising the squared distance to ``gt``, shape ``(..., J, 3)``.
    """
    _pair(pred, gt, 3, "procrustes_align")
    mp, mg = pred.mean(-2, keepdim=True), gt.mean(-2, keepdim=True)
    p, g = pred - mp, gt - mg
    u, s, vh = torch.linalg.svd(p.transpose(-1, -2) @ g)  # p^T g = U S V^T
    det = torch.linalg.det(vh.transpose(-1, -2) @ u.transpose(-1, -2))
    fix = torch.ones_like(s)
    fix[..., -1] = torch.where(det < 0, -1.0, 1.0).to(s.dtype)
    rot = vh.transpose(-1, -2) @ (fix[..., :, None] * u.transpose(-1, -2))  # g ~ R p
    scale = (s * fix).sum(-1) / (p * p).sum((-1, -2)).clamp_min(_TINY)
    return scale[..., None, None] * p @ rot.transpose(-1, -2) + mg


def pa_mpjpe(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """MPJPE after Procrustes alignment with scale (:func:`procrustes_align`).

    Args:
        pred: ``(..., J, 3)``.
        gt: ``(..., J, 3)``.
        mask: Optional ``(..., J)`` weights for the average (the alignment uses all joints).

    Returns:
        Errors, shape ``(...)``.
    """
    return mpjpe(procrustes_align(pred, gt), gt, mask)


def joint_errors_2d(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-joint 2D errors in pixels.

    Args:
        pred: ``(..., J, 2)`` pixels.
        gt: ``(..., J, 2)`` pixels.

    Returns:
        Errors, shape ``(..., J)``.
    """
    _pair(pred, gt, 2, "joint_errors_2d")
    return (pred - gt).norm(dim=-1)


def pck(
    pred: torch.Tensor,
    gt: torch.Tensor,
    threshold: float | torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Percentage of correct keypoints: fraction of joints within ``threshold``.

    Args:
        pred: ``(..., J, D)`` joints (2D pixels or 3D metres).
        gt: ``(..., J, D)``.
        threshold: Distance threshold, a number or a ``(...)`` tensor (e.g. a
            fraction of each frame's bounding-box size).
        mask: Optional ``(..., J)`` weights (1 = count the joint).

    Returns:
        Fractions in ``[0, 1]``, shape ``(...)``.
    """
    if pred.shape != gt.shape or pred.dim() < 2:
        raise ShapeError(
            f"pck: pred and gt must share a (..., J, D) shape, got "
            f"{tuple(pred.shape)} and {tuple(gt.shape)}"
        )
    thr = torch.as_tensor(threshold, dtype=pred.dtype, device=pred.device)
    ok = ((pred - gt).norm(dim=-1) <= thr[..., None]).to(pred.dtype)
    return _masked_mean(ok, mask)


def silhouette_iou(pred: torch.Tensor | np.ndarray, gt: torch.Tensor | np.ndarray
                   ) -> torch.Tensor:
    """Intersection over union of binary masks; 1 where both masks are empty.

    The one IoU of torchcap: the silhouette stage, ``torchcap segment``,
    ``torchcap eval`` and the benchmarks all call it (or :func:`mask_iou`).

    Args:
        pred: Masks ``(..., H, W)`` (bool or 0/1), a tensor or a numpy array.
        gt: Masks ``(..., H, W)``.

    Returns:
        IoU, float64, shape ``(...)``.

    Raises:
        ShapeError: If the shapes differ or have fewer than two dimensions.

    Example:
        >>> a = np.zeros((2, 3), bool); a[0] = True
        >>> float(silhouette_iou(a, np.ones((2, 3), bool)))
        0.5
    """
    device = pred.device if isinstance(pred, torch.Tensor) else torch.device("cpu")
    p, g = _bool_array(pred), _bool_array(gt)
    if p.shape != g.shape or p.ndim < 2:
        raise ShapeError(
            f"silhouette_iou: masks must share a (..., H, W) shape, got "
            f"{tuple(p.shape)} and {tuple(g.shape)}"
        )
    batch = p.shape[:-2]
    # np.count_nonzero over each flat mask: ~10x faster on the CPU than a torch bool sum
    pf, gf = p.reshape(-1, p.shape[-2] * p.shape[-1]), g.reshape(-1, g.shape[-2] * g.shape[-1])
    inter = np.array([np.count_nonzero(a & b) for a, b in zip(pf, gf, strict=True)], np.float64)
    union = np.array([np.count_nonzero(a | b) for a, b in zip(pf, gf, strict=True)], np.float64)
    iou = np.divide(inter, union, out=np.ones_like(union), where=union > 0)
    return torch.from_numpy(iou.reshape(batch)).to(device)


def _bool_array(x: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x).astype(bool, copy=False)


IOU_CHUNK = 64
"""Frames per :func:`silhouette_iou` call in :func:`mask_iou` (bounds the temporaries)."""


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-frame IoU of two mask stacks ``(N, H, W)`` (1 where both are empty), as numpy.

    :func:`silhouette_iou` over :data:`IOU_CHUNK` frames at a time.

    Args:
        pred: ``(N, H, W)`` bool.
        gt: ``(N, H, W)`` bool.

    Returns:
        ``(N,)`` float64.

    Raises:
        ShapeError: If the shapes differ (naming both) or are not ``(N, H, W)``.
    """
    p, g = np.asarray(pred, dtype=bool), np.asarray(gt, dtype=bool)
    if p.shape != g.shape or p.ndim != 3:
        raise ShapeError(f"masks {p.shape} and ground-truth masks {g.shape} must share an "
                         "(N, H, W) shape")
    chunks = [silhouette_iou(p[i:i + IOU_CHUNK], g[i:i + IOU_CHUNK]).numpy()
              for i in range(0, len(p), IOU_CHUNK)]
    return np.concatenate(chunks).astype(np.float64) if chunks else np.zeros(0)


def vertex_errors(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean per-vertex distance (v2v) between meshes of the same topology.

    Args:
        pred: ``(..., V, 3)``.
        gt: ``(..., V, 3)``.

    Returns:
        Errors, shape ``(...)``.
    """
    _pair(pred, gt, 3, "vertex_errors")
    return (pred - gt).norm(dim=-1).mean(-1)


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance: mean nearest-neighbour distance both ways, averaged.

    For meshes of different topology; nearest neighbours by KD-tree (scipy).

    Args:
        a: Points ``(N, 3)``.
        b: Points ``(M, 3)``.

    Returns:
        A scalar tensor ``0.5 (mean_a d(a, b) + mean_b d(b, a))``.
    """
    check_last_dims(a, (3,), "a")
    check_last_dims(b, (3,), "b")
    if a.dim() != 2 or b.dim() != 2 or len(a) == 0 or len(b) == 0:
        raise ShapeError(
            f"chamfer_distance needs two non-empty (N, 3) point sets, got "
            f"{tuple(a.shape)} and {tuple(b.shape)}"
        )
    an = a.detach().cpu().double().numpy()
    bn = b.detach().cpu().double().numpy()
    d_ab = cKDTree(bn).query(an)[0]
    d_ba = cKDTree(an).query(bn)[0]
    return torch.tensor(0.5 * (np.mean(d_ab) + np.mean(d_ba)), dtype=a.dtype)


def _second_difference(x: torch.Tensor, name: str) -> torch.Tensor:
    if x.dim() < 3 or x.shape[-1] != 3:
        raise ShapeError(f"{name} needs a (N, J, 3) trajectory, got {tuple(x.shape)}")
    if x.shape[-3] < 3:
        raise ShapeError(f"{name} needs at least 3 frames, got {x.shape[-3]}")
    return x[..., 2:, :, :] - 2.0 * x[..., 1:-1, :, :] + x[..., :-2, :, :]


def acceleration_error(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-frame acceleration error: mean over joints of ``|a_pred - a_gt|``.

    Accelerations are second differences per frame (units per frame squared).

    Args:
        pred: Trajectories ``(..., N, J, 3)``.
        gt: ``(..., N, J, 3)``.

    Returns:
        Errors for the ``N - 2`` inner frames, shape ``(..., N - 2)``.
    """
    _pair(pred, gt, 3, "acceleration_error")
    diff = _second_difference(pred, "acceleration_error") - _second_difference(
        gt, "acceleration_error"
    )
    return diff.norm(dim=-1).mean(-1)


def jitter(pred: torch.Tensor) -> torch.Tensor:
    """Per-frame jitter: mean over joints of the acceleration magnitude ``|a_pred|``.

    Args:
        pred: Trajectories ``(..., N, J, 3)``.

    Returns:
        Values for the ``N - 2`` inner frames, shape ``(..., N - 2)`` (units per frame squared).
    """
    return _second_difference(pred, "jitter").norm(dim=-1).mean(-1)
