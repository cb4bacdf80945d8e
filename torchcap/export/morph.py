"""The non-rigid surface as morph targets of the skinned mesh: offsets, PCA, animated weights.

glTF (and any blend-shape rig) adds morph targets to the mesh *before*
skinning. The skinned position of vertex ``v`` in frame ``t`` is
``M_v(t) (x_v + d_v(t))``, ``M_v(t) = sum_j w_vj S_j(t)`` the blended
skinning matrix (:meth:`~torchcap.export.animation.JointAnimation.skinning_matrices`),
so the offset that reproduces a deformed surface ``y_v(t)`` (world frame) is
exactly::

    d_v(t) = L_v(t)^-1 (y_v(t) - M_v(t) x_v)        (L_v the linear part of M_v)

The ``N`` frames of offsets ``D (N, 3V)`` are compressed to ``K`` targets
(:func:`compress_offsets`): target 0, ``offset``, holds the mean offset plus the
lower bounds below and has weight 1 in every frame; targets ``1 .. K-1`` are
the leading principal components of ``D - mean``, each scaled by the range of
its coefficients so that its animated weight lies in ``[0, 1]`` (DCC tools
clamp shape-key values to a slider range, ``[0, 1]`` by default).
:func:`compression_error` measures what the compression loses, in the world,
against the surface it came from.

Example:
    >>> rng = np.random.default_rng(0)
    >>> d = rng.normal(size=(6, 5, 3)).astype(np.float32)
    >>> m = compress_offsets(d, 7)  # at least as many targets as frames: exact
    >>> bool(np.abs(m.reconstruct() - d).max() < 1e-5)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchcap.errors import ConfigError, ShapeError
from torchcap.export.animation import JointAnimation

MIN_TARGETS = 1
"""Fewest targets: the constant ``offset`` alone."""


@dataclass(frozen=True)
class MorphTargets:
    """Offsets compressed to morph targets (module doc).

    Attributes:
        targets: ``(K, V, 3)`` float32 offsets in the mesh space.
        weights: ``(N, K)`` float32, in ``[0, 1]``; column 0 is all ones.
        names: ``K`` target names (``offset``, ``pc01``, ...).
    """

    targets: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]

    @property
    def count(self) -> int:
        """``K``."""
        return int(self.targets.shape[0])

    def reconstruct(self) -> np.ndarray:
        """The offsets the targets give, ``(N, V, 3)`` float32."""
        k, v = self.targets.shape[:2]
        flat = self.weights @ self.targets.reshape(k, v * 3)
        return flat.reshape(len(self.weights), v, 3)


def skinning_blend(animation: JointAnimation, skin_indices: np.ndarray,
                   skin_weights: np.ndarray) -> np.ndarray:
    """``M_v(t)`` per frame and vertex, ``(N, V, 3, 4)`` (the affine rows).

    Args:
        animation: The joints' animation.
        skin_indices: ``(V, I)`` joint per influence.
        skin_weights: ``(V, I)`` weights (rows sum to 1).
    """
    mats = animation.skinning_matrices()[:, :, :3, :]  # (N, J, 3, 4)
    idx = np.asarray(skin_indices, dtype=np.int64)
    w = np.asarray(skin_weights, dtype=np.float64)
    return np.einsum("vi,nviab->nvab", w, mats[:, idx])


def surface_offsets(world_vertices: np.ndarray, rest_vertices: np.ndarray,
                    blend: np.ndarray) -> np.ndarray:
    """The mesh-space offsets ``d_v(t)`` that skin to ``world_vertices`` (module doc).

    Args:
        world_vertices: The surface per frame, world frame, ``(N, V, 3)``.
        rest_vertices: The exported mesh's vertices ``x_v``, ``(V, 3)``.
        blend: :func:`skinning_blend`, ``(N, V, 3, 4)``.

    Returns:
        ``(N, V, 3)`` float64 offsets.

    Raises:
        ShapeError: If the shapes disagree.
    """
    y = np.asarray(world_vertices, dtype=np.float64)
    x = np.asarray(rest_vertices, dtype=np.float64)
    if y.ndim != 3 or y.shape[1:] != x.shape or blend.shape != (*y.shape[:2], 3, 4):
        raise ShapeError(f"surface vertices {y.shape}, rest vertices {x.shape} and skinning "
                         f"{blend.shape} do not agree ((N, V, 3), (V, 3), (N, V, 3, 4))")
    lin = blend[..., :3]
    skinned = (lin @ x[None, :, :, None])[..., 0] + blend[..., 3]
    return np.linalg.solve(lin, (y - skinned)[..., None])[..., 0]


def compress_offsets(offsets: np.ndarray, count: int) -> MorphTargets:
    """``K = count`` morph targets with weights in ``[0, 1]`` (module doc).

    Args:
        offsets: ``(N, V, 3)`` mesh-space offsets per frame.
        count: ``K >= 1``: the ``offset`` target and ``K - 1`` principal components
            (fewer when the offsets have lower rank).

    Returns:
        The :class:`MorphTargets`.

    Raises:
        ConfigError: If ``count < 1``.
        ShapeError: If ``offsets`` is not ``(N, V, 3)`` or not finite.
    """
    if int(count) < MIN_TARGETS:
        raise ConfigError(f"export.morph_targets must be at least {MIN_TARGETS}, got {count}")
    d = np.asarray(offsets, dtype=np.float64)
    if d.ndim != 3 or d.shape[2] != 3 or len(d) < 1:
        raise ShapeError(f"offsets must have shape (N, V, 3) with N >= 1, got {d.shape}")
    if not np.isfinite(d).all():
        raise ShapeError("offsets hold NaN or inf")
    n, v = d.shape[:2]
    flat = d.reshape(n, v * 3)
    mean = flat.mean(0)
    centred = flat - mean
    comps = min(int(count) - 1, n - 1)
    basis = np.zeros((0, v * 3))
    coef = np.zeros((n, 0))
    if comps > 0:
        # the N x N Gram matrix: N frames are far fewer than 3V coordinates
        gram = centred @ centred.T
        evals, evecs = np.linalg.eigh(gram)
        order = np.argsort(evals)[::-1][:comps]
        keep = order[evals[order] > 1e-12 * max(float(evals.max()), 1e-30)]
        sv = np.sqrt(evals[keep])
        basis = (evecs[:, keep].T @ centred) / sv[:, None]  # orthonormal rows
        coef = centred @ basis.T
    lo, hi = coef.min(0), coef.max(0)
    span = np.maximum(hi - lo, 1e-12)
    first = mean + lo @ basis
    targets = np.concatenate([first[None], span[:, None] * basis]).reshape(-1, v, 3)
    weights = np.concatenate([np.ones((n, 1)), (coef - lo) / span], axis=1)
    names = ("offset", *(f"pc{k:02d}" for k in range(1, len(targets))))
    return MorphTargets(targets.astype(np.float32), np.clip(weights, 0.0, 1.0).astype(np.float32),
                        names)


def compression_error(morph: MorphTargets, offsets: np.ndarray, blend: np.ndarray
                      ) -> np.ndarray:
    """Per frame and vertex, how far the targets' skinned surface is from the true one, metres.

    Args:
        morph: The compressed targets.
        offsets: The exact offsets they came from, ``(N, V, 3)``.
        blend: :func:`skinning_blend`, ``(N, V, 3, 4)``.

    Returns:
        ``(N, V)`` distances ``|L_v (d_hat - d)|``.
    """
    diff = morph.reconstruct().astype(np.float64) - np.asarray(offsets, dtype=np.float64)
    return np.linalg.norm((blend[..., :3] @ diff[..., None])[..., 0], axis=-1)


CHUNK_FRAMES = 32
"""Frames whose skinning matrices are blended at once (bounds the memory)."""


@dataclass(frozen=True)
class SurfaceMorph:
    """A deformed surface sequence as morph targets, with what the compression loses.

    Attributes:
        morph: The targets and weights.
        error_mean_mm: Mean distance over frames and vertices, millimetres.
        error_max_mm: Largest distance, millimetres.
    """

    morph: MorphTargets
    error_mean_mm: float
    error_max_mm: float

    def describe(self) -> str:
        """One line: the targets and their error."""
        return (f"{self.morph.count} morph targets; compression error mean "
                f"{self.error_mean_mm:.2f} mm, max {self.error_max_mm:.2f} mm")


def surface_morph(animation: JointAnimation, rest_vertices: np.ndarray, skin_indices: np.ndarray,
                  skin_weights: np.ndarray, world_vertices: np.ndarray, count: int
                  ) -> SurfaceMorph:
    """Offsets of a world-frame surface sequence, compressed to ``count`` targets (module doc).

    Args:
        animation: The joints' animation (``N`` frames).
        rest_vertices: The exported mesh's vertices, ``(V, 3)``.
        skin_indices: ``(V, I)``.
        skin_weights: ``(V, I)``.
        world_vertices: The deformed surface per frame, world frame, ``(N, V, 3)``.
        count: Targets ``K``.

    Returns:
        The :class:`SurfaceMorph`.

    Raises:
        ConfigError: If ``count < 1``.
        ShapeError: If the shapes disagree or a value is not finite.
    """
    y = np.asarray(world_vertices)
    n = animation.num_frames
    if y.ndim != 3 or len(y) != n:
        raise ShapeError(f"the surface has shape {y.shape}; the motion has {n} frames")
    if not np.isfinite(y).all():
        raise ShapeError("the surface holds NaN or inf; nothing to export")
    offsets = np.empty(y.shape, dtype=np.float64)
    for s in range(0, n, CHUNK_FRAMES):
        part = _frames(animation, s, s + CHUNK_FRAMES)
        blend = skinning_blend(part, skin_indices, skin_weights)
        offsets[s:s + CHUNK_FRAMES] = surface_offsets(y[s:s + CHUNK_FRAMES], rest_vertices, blend)
    morph = compress_offsets(offsets, count)
    total, worst = 0.0, 0.0
    for s in range(0, n, CHUNK_FRAMES):
        part = _frames(animation, s, s + CHUNK_FRAMES)
        blend = skinning_blend(part, skin_indices, skin_weights)
        sub = MorphTargets(morph.targets, morph.weights[s:s + CHUNK_FRAMES], morph.names)
        err = compression_error(sub, offsets[s:s + CHUNK_FRAMES], blend)
        total += float(err.sum())
        worst = max(worst, float(err.max()))
    count_vf = int(np.prod(offsets.shape[:2]))
    return SurfaceMorph(morph, 1000.0 * total / max(count_vf, 1), 1000.0 * worst)


def _frames(animation: JointAnimation, start: int, stop: int) -> JointAnimation:
    return JointAnimation(animation.world[start:stop], animation.translations[start:stop],
                          animation.rotations[start:stop], animation.bind_positions,
                          animation.rest_offsets)


__all__ = ["CHUNK_FRAMES", "MIN_TARGETS", "MorphTargets", "SurfaceMorph", "compress_offsets",
           "compression_error", "skinning_blend", "surface_morph", "surface_offsets"]
