"""Left/right consistency of 2D joint detections over time.

Single-image regressors sometimes label a limb pair the wrong way round for a
few frames: the person faces the camera, but the network reads a back view and
calls the left arm and leg the right ones (BlazePose does this near the turning
points of a jumping jack). Every joint of the pair then jumps across the body
and back again, which no smoothness term can absorb.

:func:`consistent_sides` finds, for each limb pair (arms, legs), the labelling
per frame that makes the 2D motion smoothest: a two-state Viterbi over the
frames with a person, where a transition costs the confidence-weighted squared
2D displacement of the pair's six joints between consecutive frames (in units
of the person's median 2D height), and each relabelled frame costs ``cost``. A
short run of swapped frames is then cheaper to relabel than to jump over, while
a long run, or a pair whose two sides overlap in the image, stays as detected.
:func:`swap_sides` applies the result.

Example:
    >>> import torch
    >>> pts = torch.zeros(1, 16, 2)
    >>> pts[0, 4], pts[0, 7] = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 0.0])
    >>> swap_sides(pts, torch.tensor([[True, False]]))[0, 4].tolist()
    [-1.0, 0.0]
"""

from __future__ import annotations

import numpy as np
import torch

from torchcap.errors import ConfigError, ShapeError
from torchcap.rig.joints import JOINT_INDEX, NUM_JOINTS

SIDE_GROUPS: tuple[tuple[str, tuple[int, ...], tuple[int, ...]], ...] = tuple(
    (name, tuple(JOINT_INDEX[f"left_{j}"] for j in chain),
     tuple(JOINT_INDEX[f"right_{j}"] for j in chain))
    for name, chain in (("arms", ("shoulder", "elbow", "wrist")),
                        ("legs", ("hip", "knee", "ankle"))))
"""``(name, left joints, right joints)`` of each limb pair (joint indices)."""


def _permutations() -> torch.Tensor:
    """``(G, 16)`` joint index permutation that swaps group ``g``."""
    perms = []
    for _, left, right in SIDE_GROUPS:
        p = list(range(NUM_JOINTS))
        for a, b in zip(left, right, strict=True):
            p[a], p[b] = b, a
        perms.append(p)
    return torch.tensor(perms)


def swap_sides(values: torch.Tensor, swapped: torch.Tensor) -> torch.Tensor:
    """Exchange the left and right joints of the limb pairs marked in ``swapped``.

    Args:
        values: ``(N, 16, ...)`` per-joint values (2D or 3D joints, confidences).
        swapped: ``(N, G)`` bool, ``G = len(SIDE_GROUPS)``.

    Returns:
        ``(N, 16, ...)``, a new tensor.

    Raises:
        ShapeError: If the shapes disagree.
    """
    n = values.shape[0]
    if values.dim() < 2 or values.shape[1] != NUM_JOINTS \
            or tuple(swapped.shape) != (n, len(SIDE_GROUPS)):
        raise ShapeError(f"swap_sides: values (N, 16, ...) and swapped (N, {len(SIDE_GROUPS)}) "
                         f"expected, got {tuple(values.shape)} and {tuple(swapped.shape)}")
    index = torch.arange(NUM_JOINTS).expand(n, NUM_JOINTS).clone()
    for g, perm in enumerate(_permutations()):
        index = torch.where(swapped[:, g, None], perm[index], index)
    gather = index.reshape(n, NUM_JOINTS, *([1] * (values.dim() - 2))).expand_as(values)
    return values.gather(1, gather)


def consistent_sides(
    joints2d: torch.Tensor,
    conf2d: torch.Tensor,
    valid: torch.Tensor,
    *,
    cost: float,
    min_confidence: float = 0.0,
) -> torch.Tensor:
    """Which frames' limb pairs to relabel so that the 2D motion is smoothest.

    Args:
        joints2d: ``(N, 16, 2)`` pixels (NaN allowed where missing).
        conf2d: ``(N, 16)`` confidences.
        valid: ``(N,)`` bool, a person was detected.
        cost: Penalty of one relabelled frame, in squared person heights
            summed over a pair's six joints (``> 0``).
        min_confidence: Joints below this confidence do not count.

    Returns:
        ``(N, G)`` bool: True where the pair ``SIDE_GROUPS[g]`` of that frame
        should be swapped (always False in frames without a person).

    Raises:
        ShapeError: If the shapes disagree.
        ConfigError: If ``cost`` is not positive.
    """
    n = joints2d.shape[0]
    if tuple(joints2d.shape) != (n, NUM_JOINTS, 2) or tuple(conf2d.shape) != (n, NUM_JOINTS) \
            or tuple(valid.shape) != (n,):
        raise ShapeError(f"consistent_sides: joints2d (N, 16, 2), conf2d (N, 16), valid (N,) "
                         f"expected, got {tuple(joints2d.shape)}, {tuple(conf2d.shape)}, "
                         f"{tuple(valid.shape)}")
    if not cost > 0:
        raise ConfigError(f"consistent_sides: cost must be > 0, got {cost}")
    groups = len(SIDE_GROUPS)
    out = torch.zeros(n, groups, dtype=torch.bool)
    dt = torch.float64
    pts, conf = joints2d.to(dt), conf2d.to(dt)
    ok = torch.isfinite(pts).all(-1) & (conf >= min_confidence) & valid.to(torch.bool)[:, None]
    w = torch.where(ok, conf, torch.zeros_like(conf))
    frames = torch.nonzero(ok.any(-1)).flatten()
    if frames.numel() < 2:
        return out
    pts, w = pts[frames].nan_to_num(0.0), w[frames]
    used = w > 0
    big = torch.finfo(dt).max
    top = torch.where(used, pts[..., 1], torch.full_like(w, big)).amin(-1)
    bottom = torch.where(used, pts[..., 1], torch.full_like(w, -big)).amax(-1)
    height = float((bottom - top)[used.sum(-1) >= 2].median()) if bool(
        (used.sum(-1) >= 2).any()) else 1.0
    pts = pts / max(height, 1.0)
    perms = _permutations()
    # states[s] of group g: the pair's six joints as labelled (s = 0) or swapped (s = 1)
    trans = []
    for g, (_, left, right) in enumerate(SIDE_GROUPS):
        idx = torch.tensor(left + right)
        xs = torch.stack([pts[:, idx], pts[:, perms[g][idx]]], 1)      # (M, 2, 6, 2)
        ws = torch.stack([w[:, idx], w[:, perms[g][idx]]], 1)          # (M, 2, 6)
        d = (xs[1:, None] - xs[:-1, :, None]).square().sum(-1)        # (M-1, prev, cur, 6)
        wt = torch.minimum(ws[1:, None], ws[:-1, :, None])
        trans.append((wt * d).sum(-1))                                 # (M-1, 2, 2)
    t = torch.stack(trans, 1).numpy()                                  # (M-1, G, 2, 2)
    m = frames.numel()
    unary = np.array([0.0, cost])
    acc = np.tile(unary, (groups, 1))                                  # (G, 2)
    back = np.zeros((m, groups, 2), dtype=np.int64)
    for k in range(1, m):
        cand = acc[:, :, None] + t[k - 1]                              # (G, prev, cur)
        back[k] = cand.argmin(1)
        acc = cand.min(1) + unary
    state = acc.argmin(-1)
    path = np.zeros((m, groups), dtype=bool)
    for k in range(m - 1, -1, -1):
        path[k] = state.astype(bool)
        state = back[k, np.arange(groups), state]
    out[frames] = torch.from_numpy(path)
    return out
