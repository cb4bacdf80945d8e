"""Lambert shading of rasterised meshes, compositing and image conversions.

Images are RGB, shape ``(H, W, 3)``: float in ``[0, 1]`` (torch tensors) inside
torchcap, ``uint8`` (numpy) at the boundary to files and OpenCV (see
:func:`to_uint8`). Light directions are in the camera frame (``x`` right,
``y`` down, ``z`` forward) and point *towards* the light.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import vertex_normals
from torchcap.render.rasterize import Fragments, rasterize

DEFAULT_LIGHT_DIR = (-0.3, -0.5, -1.0)
"""Towards the light: above (``-y``), left of (``-x``) and behind the camera (``-z``)."""

DEFAULT_AMBIENT = 0.3
"""Ambient light intensity (fraction of the albedo seen with no direct light)."""

DEFAULT_DIFFUSE = 0.7
"""Directional light intensity; ``ambient + diffuse = 1`` for a surface facing the light."""

DEFAULT_COLOR = (0.72, 0.72, 0.75)
"""Albedo of meshes without vertex colours: a light, slightly bluish grey."""

DEFAULT_BACKGROUND = (1.0, 1.0, 1.0)
"""Background colour when no background image is given: white."""

UINT8_MAX = 255

ImageLike = torch.Tensor | np.ndarray
Texture = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""A procedural texture: ``(coords (M, C), albedo (M, 3)) -> albedo (M, 3)``."""
ColorLike = ImageLike | Sequence[float] | float


def as_float_image(image: ImageLike, name: str = "image") -> torch.Tensor:
    """An ``(H, W, 3)`` image as a float tensor in ``[0, 1]``.

    Args:
        image: ``uint8`` (scaled by 1/255) or float (clamped) image, numpy or torch,
            shape ``(H, W, 3)``; ``(H, W)`` greyscale is broadcast to three channels.
        name: Argument name for error messages.

    Returns:
        Float tensor ``(H, W, 3)``; float64 for float64 input, else the default dtype.

    Raises:
        ShapeError: If the shape or dtype is not an image.
    """
    t = torch.as_tensor(image) if isinstance(image, np.ndarray) else image
    if not isinstance(t, torch.Tensor):
        raise ShapeError(
            f"{name} must be a numpy array or torch tensor, got {type(image).__name__}")
    if t.dim() == 2:
        t = t[..., None].expand(*t.shape, 3)
    if t.dim() != 3 or t.shape[-1] != 3:
        raise ShapeError(f"{name} must have shape (H, W, 3) or (H, W), got {tuple(t.shape)}")
    if t.dtype == torch.uint8:
        return t.to(torch.get_default_dtype()) / UINT8_MAX
    if not t.is_floating_point():
        raise ShapeError(f"{name} must be uint8 or floating point, got {t.dtype}")
    return t.clamp(0.0, 1.0)


def to_uint8(image: ImageLike) -> np.ndarray:
    """Convert a float ``[0, 1]`` (or uint8) image ``(H, W, 3)`` to a numpy ``uint8`` array.

    Example:
        >>> import torch
        >>> to_uint8(torch.tensor([[[0.0, 0.5, 1.0]]])).tolist()
        [[[0, 128, 255]]]
    """
    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        return image
    t = as_float_image(image).detach().cpu()
    return (t * UINT8_MAX).round().to(torch.uint8).numpy()


def _background(background: ColorLike | None, h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    if background is None:
        background = DEFAULT_BACKGROUND
    if isinstance(background, (torch.Tensor, np.ndarray)) and np.ndim(background) >= 2:
        bg = as_float_image(background, "background").to(like)
        if bg.shape[:2] != (h, w):
            raise ShapeError(f"background image must be {h}x{w} (H x W), got {tuple(bg.shape[:2])}")
        return bg
    return _color(background, "background", like).expand(h, w, 3)


def _color(value: ColorLike, name: str, like: torch.Tensor) -> torch.Tensor:
    c = torch.as_tensor(np.asarray(value, dtype=np.float64)).to(like)
    if c.dim() == 0:
        c = c.expand(3)
    if c.shape != (3,):
        raise ShapeError(
            f"{name} must be a colour of 3 numbers in [0, 1], got shape {tuple(c.shape)}")
    return c.clamp(0.0, 1.0)


def shade(
    fragments: Fragments,
    vertices_cam: torch.Tensor,
    faces: torch.Tensor,
    colors: ColorLike | None = None,
    *,
    normals: torch.Tensor | None = None,
    light_dir: Sequence[float] | torch.Tensor = DEFAULT_LIGHT_DIR,
    ambient: float = DEFAULT_AMBIENT,
    diffuse: float = DEFAULT_DIFFUSE,
    background: ColorLike | None = None,
    two_sided: bool = True,
    texcoords: torch.Tensor | None = None,
    texture: Texture | None = None,
) -> torch.Tensor:
    """Lambert-shade rasterised fragments and composite them over a background.

    ``rgb = albedo * (ambient + diffuse * max(0, n . l))`` with ``n`` the
    interpolated (renormalised) vertex normal and ``l`` the unit light direction.

    Args:
        fragments: Output of :func:`~torchcap.render.rasterize.rasterize` for
            ``vertices_cam`` (unbatched, ``(H, W)`` maps).
        vertices_cam: Camera-frame vertices, shape ``(V, 3)``.
        faces: Triangles, shape ``(F, 3)``.
        colors: Per-vertex RGB ``(V, 3)`` in ``[0, 1]``, one colour ``(3,)``, or
            ``None`` for :data:`DEFAULT_COLOR`.
        normals: Vertex normals ``(V, 3)``; default area-weighted normals of the mesh.
        light_dir: Direction towards the light, camera frame, shape ``(3,)``.
        ambient: Ambient intensity.
        diffuse: Directional intensity.
        background: Image ``(H, W, 3)`` (float ``[0, 1]`` or ``uint8``) or a
            colour; default :data:`DEFAULT_BACKGROUND`.
        two_sided: Flip normals that face away from the camera (lit back faces).
        texcoords: Per-vertex texture coordinates ``(V, C)`` (e.g. rest-pose
            positions for a solid texture), interpolated per pixel for ``texture``.
        texture: Procedural texture ``texture(coords (M, C), albedo (M, 3)) ->
            albedo (M, 3)`` applied per pixel; needs ``texcoords``.

    Returns:
        Image ``(H, W, 3)`` in ``[0, 1]``, dtype of ``vertices_cam``.

    Raises:
        ShapeError: If shapes disagree.
    """
    if not isinstance(vertices_cam, torch.Tensor) or vertices_cam.dim() != 2 \
            or vertices_cam.shape[-1] != 3 or not vertices_cam.is_floating_point():
        shape = tuple(vertices_cam.shape) if isinstance(vertices_cam, torch.Tensor) else "?"
        raise ShapeError(f"vertices_cam must be a float tensor of shape (V, 3), got {shape}")
    if fragments.face_index.dim() != 2:
        raise ShapeError("shade takes unbatched fragments with (H, W) maps; loop over the batch")
    h, w = fragments.face_index.shape
    num_v = vertices_cam.shape[0]
    like = vertices_cam
    faces = faces.to(device=like.device, dtype=torch.long)
    if normals is None:
        normals = vertex_normals(vertices_cam, faces)
    if normals.shape != vertices_cam.shape:
        raise ShapeError(
            f"normals must have shape {tuple(vertices_cam.shape)}, got {tuple(normals.shape)}")
    albedo: torch.Tensor
    if colors is None:
        albedo = torch.tensor(DEFAULT_COLOR).to(like).expand(num_v, 3)
    elif isinstance(colors, (torch.Tensor, np.ndarray)) and np.ndim(colors) == 2:
        albedo = torch.as_tensor(colors).to(like)
        if albedo.shape != (num_v, 3):
            raise ShapeError(f"colors must have shape ({num_v}, 3), got {tuple(albedo.shape)}")
        albedo = albedo.clamp(0.0, 1.0)
    else:
        albedo = _color(colors, "colors", like).expand(num_v, 3)
    light = torch.as_tensor(light_dir).to(like)
    if light.shape != (3,) or not bool(light.norm() > 0):
        raise ShapeError(f"light_dir must be a non-zero 3-vector, got {light.tolist()}")
    light = light / light.norm()

    image = _background(background, h, w, like).clone()
    mask = fragments.mask
    if not bool(mask.any()):
        return image
    corner = faces[fragments.face_index[mask]]  # (M, 3)
    bary = fragments.bary[mask].to(like)[..., None]  # (M, 3, 1)
    n = (bary * normals[corner]).sum(-2)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(n.dtype).tiny)
    if two_sided:
        point = (bary * vertices_cam[corner]).sum(-2)  # the camera sits at the origin
        n = torch.where(((n * point).sum(-1) > 0)[:, None], -n, n)
    lambert = (n @ light).clamp_min(0.0)
    pixel_albedo = (bary * albedo[corner]).sum(-2)
    if texture is not None:
        if texcoords is None or texcoords.dim() != 2 or texcoords.shape[0] != num_v:
            got = None if texcoords is None else tuple(texcoords.shape)
            raise ShapeError(f"texture needs texcoords of shape ({num_v}, C), got {got}")
        coords = (bary * texcoords.to(like)[corner]).sum(-2)
        pixel_albedo = texture(coords, pixel_albedo).clamp(0.0, 1.0)
    rgb = pixel_albedo * (ambient + diffuse * lambert)[:, None]
    image[mask] = rgb.clamp(0.0, 1.0)
    return image


def render_mesh(
    vertices_cam: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    colors: ColorLike | None = None,
    *,
    background: ColorLike | None = None,
    **shading: object,
) -> tuple[torch.Tensor, Fragments]:
    """Rasterise and shade in one call.

    Args:
        vertices_cam: Camera-frame vertices, shape ``(V, 3)``.
        faces: Triangles, shape ``(F, 3)``.
        camera: The camera (pinhole part).
        colors: As for :func:`shade`.
        background: As for :func:`shade`.
        **shading: Further keyword arguments of :func:`shade`.

    Returns:
        ``(image (H, W, 3) in [0, 1], fragments)``.

    Example:
        >>> import torch
        >>> from torchcap.camera import Camera
        >>> verts = torch.tensor([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]])
        >>> cam = Camera.from_fov(16, 16, 60.0)
        >>> image, frags = render_mesh(verts, torch.tensor([[0, 1, 2]]), cam)
        >>> tuple(image.shape), bool(frags.mask[8, 8])
        ((16, 16, 3), True)
    """
    fragments = rasterize(vertices_cam, faces, camera)
    image = shade(fragments, vertices_cam, faces, colors, background=background,
                  **shading)  # type: ignore[arg-type]
    return image, fragments


def overlay(
    image: ImageLike,
    rendered: ImageLike,
    mask: torch.Tensor | np.ndarray,
    alpha: float = 0.6,
) -> torch.Tensor:
    """Alpha-blend a render over a frame where ``mask`` is set.

    Args:
        image: The frame, ``(H, W, 3)``, float ``[0, 1]`` or ``uint8``.
        rendered: The render, same size.
        mask: Where to blend, ``(H, W)`` bool (or float coverage in ``[0, 1]``).
        alpha: Opacity of the render, in ``[0, 1]``.

    Returns:
        Float image ``(H, W, 3)`` in ``[0, 1]``: ``image`` outside the mask and
        ``(1 - alpha) * image + alpha * rendered`` inside.

    Raises:
        ShapeError: If sizes disagree or ``alpha`` is outside ``[0, 1]``.
    """
    if not (isinstance(alpha, (int, float)) and 0.0 <= alpha <= 1.0):
        raise ShapeError(f"alpha must be in [0, 1], got {alpha!r}")
    base = as_float_image(image, "image")
    top = as_float_image(rendered, "rendered").to(base)
    m = torch.as_tensor(mask).to(device=base.device)
    if top.shape != base.shape or m.shape != base.shape[:2]:
        raise ShapeError(f"image {tuple(base.shape)}, rendered {tuple(top.shape)} and mask "
                         f"{tuple(m.shape)} must share (H, W)")
    weight = (m.to(base.dtype).clamp(0.0, 1.0) * alpha)[..., None]
    return base * (1.0 - weight) + top * weight
