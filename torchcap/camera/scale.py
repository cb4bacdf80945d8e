"""Reference pixels: image-space residuals that do not depend on the video's resolution.

The fitting stages weigh residuals in pixels (2D joints, silhouette point-to-line distances)
against residuals in metres (3D joints, E_stab, E_arap) and against motion priors. Measured in
the video's own pixels, the same scene filmed at twice the resolution would weigh its image
terms four times as much: the detector's and the silhouette's errors (clothing the template
lacks, a joint's offset) grow with the actor's size in pixels, so the image terms would
overrule the priors the stages were tuned with. So a view finer than the reference measures
its image residuals in **reference pixels**, pixels of a view in which the actor is seen at
:data:`REFERENCE_PX_PER_M` pixels per metre:

    r_ref = r_px * min(1, REFERENCE_PX_PER_M * z / f),

with ``z`` the actor's depth in that frame (the root's camera-frame ``z``) and ``f`` the
focal length in pixels (the mean of ``fx`` and ``fy``). A coarser view keeps its own pixels:
there a pixel's quantisation, the same size in every video, is the larger error (weighed up
to a reference of 200 px per metre, the exact silhouettes of a 200x150 test scene pulled the
model 10 cm towards the camera). The stages' pixel-valued settings (``huber_px``, and the
weights quoted "against pixels^2") are in these units. The reference sits at the low end of
the views the weights were tuned on (the synthetic 854x480 sequences of BENCHMARKS.md show the
actor at 190-265 px per metre): their root-relative errors move by about a millimetre, and a
1708x960 video of a scene fits close to its 854x480 version (``tools/bench_resolution.py``),
which a reference at the finest tuned view (270) did not do as well. At 200 px per metre a
1.75 m actor is 350 px tall.
"""

from __future__ import annotations

import math

import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError

REFERENCE_PX_PER_M = 200.0
"""Pixels per metre at the actor in the reference view."""

DEPTH_WINDOW = 15
"""Frames of the rolling median the pose stage takes its depths through (half a second)."""


def reference_scale(camera: Camera, depth: torch.Tensor,
                    px_per_m: float = REFERENCE_PX_PER_M) -> torch.Tensor:
    """Per-frame factors ``(N,)`` from image pixels to reference pixels.

    Args:
        camera: The video's camera.
        depth: ``(N,)`` the actor's depth per frame, metres (the root's ``z``).
            Frames whose depth is not finite or not positive take the median of the
            others (the depth at which the actor is seen at ``px_per_m`` when there
            is none, a factor of 1).
        px_per_m: Pixels per metre of the reference view (the ``solver`` section's
            ``reference_px_per_m``); 0 keeps the video's own pixels (factors of 1).

    Returns:
        ``(N,)`` float64: ``min(1, px_per_m * z / f)``.

    Raises:
        ShapeError: If ``depth`` is not one-dimensional or ``px_per_m`` is negative or
            not finite.
    """
    z = torch.as_tensor(depth, dtype=torch.float64).detach().cpu()
    if z.dim() != 1:
        raise ShapeError(f"depth must have shape (N,), got {tuple(z.shape)}")
    if not (math.isfinite(px_per_m) and px_per_m >= 0.0):
        raise ShapeError(f"px_per_m must be a finite number >= 0, got {px_per_m!r}")
    if px_per_m == 0.0:
        return torch.ones_like(z)
    k = camera.K.detach().to(device="cpu", dtype=torch.float64)
    f = 0.5 * float(k[0, 0] + k[1, 1])
    ok = torch.isfinite(z) & (z > 0)
    if not bool(ok.all()):
        fill = float(z[ok].median()) if bool(ok.any()) else f / px_per_m
        z = torch.where(ok, z, torch.full_like(z, fill))
    return (px_per_m * z / f).clamp(max=1.0)


def rolling_median(depth: torch.Tensor, window: int = DEPTH_WINDOW) -> torch.Tensor:
    """``(N,)`` median of each frame's depth and its neighbours', ``window`` frames in all.

    The pose stage's starting depths are per frame and noisy: one frame that comes out
    nearer would weigh its pixels differently from its neighbours. The median over a
    window follows an actor who walks towards the camera and ignores such a frame.
    Non-finite or non-positive depths take no part (a window with none keeps the
    frame's own value, which :func:`reference_scale` then fills).

    Args:
        depth: ``(N,)`` depths, metres.
        window: Frames in each window (odd; at the ends the window is cut short).

    Returns:
        ``(N,)`` float64 tensor.

    Raises:
        ShapeError: If ``depth`` is not one-dimensional or ``window`` is not a positive
            odd integer.

    Example:
        >>> rolling_median(torch.tensor([4.0, 4.0, 3.0, 4.0, 4.0]), 3).tolist()
        [4.0, 4.0, 4.0, 4.0, 4.0]
    """
    z = torch.as_tensor(depth, dtype=torch.float64).detach().cpu()
    if z.dim() != 1:
        raise ShapeError(f"depth must have shape (N,), got {tuple(z.shape)}")
    if isinstance(window, bool) or not isinstance(window, int) or window < 1 \
            or window % 2 == 0:
        raise ShapeError(f"window must be a positive odd number of frames, got {window!r}")
    if z.numel() == 0:
        return z.clone()
    h = window // 2
    ok = torch.isfinite(z) & (z > 0)
    nan = torch.full((h,), math.nan, dtype=torch.float64)
    windows = torch.cat([nan, torch.where(ok, z, math.nan), nan]).unfold(0, window, 1)
    med = windows.nanmedian(dim=1).values  # the lower middle value for an even count
    return torch.where(torch.isnan(med), z, med)


__all__ = ["DEPTH_WINDOW", "REFERENCE_PX_PER_M", "reference_scale", "rolling_median"]
