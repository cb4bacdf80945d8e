"""Second differences of parameter trajectories: a smoothness term that keeps real motion.

``E_acc = (1/n) sum_t |Lambda (s_{t+1} - 2 s_t + s_{t-1})|^2`` over a window of ``n``
frames penalises each parameter's acceleration. Unlike the DCT null-space term
(:mod:`torchcap.pose.dct`), which removes every frequency above the ``K`` lowest
whatever their size, it only prices fast changes, so a true motion with sharp
turns (a walk's heel strikes, a jumping jack's turning points) is not flattened.
The silhouette refinement uses it (``refine.w_accel``).

Example:
    >>> import torch
    >>> d = second_difference(4, 1).to_dense()
    >>> d
    tensor([[ 1., -2.,  1.,  0.],
            [ 0.,  1., -2.,  1.]], dtype=torch.float64)
"""

from __future__ import annotations

import math

import torch

from torchcap.errors import ConfigError
from torchcap.solve import SparseLinearResidual


def second_difference(num_frames: int, block: int) -> torch.Tensor:
    """Sparse ``(block (n - 2), block n)`` second-difference operator, frame-major variables.

    Row ``block t + j`` is ``x[t, j] - 2 x[t + 1, j] + x[t + 2, j]`` for the ``block``
    variables ``j`` of each frame.

    Args:
        num_frames: ``n >= 3``.
        block: Variables per frame, ``>= 1``.

    Raises:
        ConfigError: If ``n < 3`` or ``block < 1``.
    """
    if num_frames < 3 or block < 1:
        raise ConfigError(f"second differences need n >= 3 frames and block >= 1, got "
                          f"n={num_frames}, block={block}")
    rows = torch.arange((num_frames - 2) * block)
    t, j = rows // block, rows % block
    cols = torch.stack([t * block + j, (t + 1) * block + j, (t + 2) * block + j], 1)
    vals = torch.tensor([1.0, -2.0, 1.0], dtype=torch.float64).expand(len(rows), 3)
    idx = torch.stack([rows[:, None].expand(-1, 3).reshape(-1), cols.reshape(-1)])
    return torch.sparse_coo_tensor(idx, vals.reshape(-1),
                                   ((num_frames - 2) * block, num_frames * block),
                                   check_invariants=True).coalesce()


def accel_penalty(num_frames: int, weight: float, block: int) -> list[SparseLinearResidual]:
    """``E_acc`` of a window as the solver's linear term: ``[]`` when it is off or too short.

    The term is ``(weight / n) |D2 x|^2`` with ``D2`` the :func:`second_difference` of the
    frame-major variables (``Lambda s``, ``block`` per frame). It is off for
    ``weight <= 0`` and has nothing to penalise for fewer than 3 frames.

    Example:
        >>> [t.name for t in accel_penalty(10, 30.0, 33)], accel_penalty(2, 30.0, 33)
        (['accel'], [])
    """
    if weight <= 0 or num_frames < 3:
        return []
    return [SparseLinearResidual(second_difference(num_frames, block),
                                 sqrt_weight=math.sqrt(weight / num_frames), name="accel")]
