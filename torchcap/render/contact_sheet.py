"""Turntable-style views of a body mesh, contact sheets and atomic PNG writes.

Views rotate the *actor*, not the camera: the camera sits at the origin
looking down ``+z`` (camera frame ``x`` right, ``y`` down), and the mesh is
turned about the vertical axis through the centre of its bounding box, then
pushed to a distance that frames it. With the body-frame convention of
:mod:`torchcap.rig.joints` (``+x`` the actor's left, ``+y`` down, ``+z``
the actor's back), yaw 0 shows the actor's front, ``"left"`` (alias
``"side"``, yaw +90 degrees about ``+y``) turns the actor's left side towards
the camera, ``"back"`` is yaw 180 and ``"right"`` is yaw -90.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import torch

from torchcap.atomic import atomic_path
from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError, TorchcapError
from torchcap.render.shading import ColorLike, ImageLike, render_mesh, to_uint8
from torchcap.rig.template import Template

VIEW_YAW_DEG: dict[str, float] = {
    "front": 0.0,
    "left": 90.0,
    "side": 90.0,
    "back": 180.0,
    "right": -90.0,
}
"""Named views: rotation of the actor about the vertical ``+y`` axis, degrees."""

DEFAULT_FOV_DEG = 30.0
"""Horizontal field of view of the view cameras; narrow, for little perspective distortion."""

FRAME_MARGIN = 1.08
"""Extra room around the framed body, as a factor on the tight camera distance."""

DEFAULT_VIEW_SIZE = (256, 256)
"""``(W, H)`` of a rendered view, pixels."""

SHEET_GAP_PX = 4
"""Gap between contact-sheet tiles, pixels."""

SHEET_BACKGROUND = (255, 255, 255)
"""Contact-sheet background (and blank cells), RGB."""

_LABEL_FONT = cv2.FONT_HERSHEY_SIMPLEX
_LABEL_SCALE_PER_PX = 0.5 / 256  # text scale per pixel of tile height: 0.5 on 256-pixel tiles
_LABEL_MIN_SCALE = 0.35
_LABEL_MARGIN_PX = 6
_LABEL_COLOR = (20, 20, 20)
_LABEL_OUTLINE = (255, 255, 255)


class Framing(NamedTuple):
    """Where the view cameras put a body.

    Attributes:
        center: Centre of the body's bounding box in the input frame, shape ``(3,)``;
            the vertical axis through it is the turntable axis.
        distance: Camera-to-centre distance, metres.
    """

    center: torch.Tensor
    distance: float


def compute_framing(
    points: torch.Tensor,
    size: tuple[int, int] = DEFAULT_VIEW_SIZE,
    fov_deg: float = DEFAULT_FOV_DEG,
    margin: float = FRAME_MARGIN,
) -> Framing:
    """A camera distance that keeps ``points`` in view from every yaw.

    The distance is ``r + margin * max(h / tan(fov_y / 2), r / tan(fov_x / 2))``
    with ``h`` half the vertical extent and ``r`` the largest horizontal
    distance from the vertical axis through the bounding-box centre, so the
    body stays inside the image for any rotation about that axis. Frame a whole
    sequence by passing all its vertices, ``(N * V, 3)``, to get one fixed camera.

    Args:
        points: Points, shape ``(..., 3)``, metres (at least one).
        size: ``(W, H)`` of the image, pixels.
        fov_deg: Horizontal field of view, degrees.
        margin: Factor ``>= 1`` of extra room.

    Returns:
        The :class:`Framing`.

    Raises:
        ShapeError: If ``points`` is empty or not ``(..., 3)``.
    """
    w, h = _check_size(size)
    if not isinstance(points, torch.Tensor) or points.shape[-1:] != (3,) or points.numel() == 0:
        raise ShapeError("points must be a non-empty tensor of shape (..., 3)")
    pts = points.detach().reshape(-1, 3).double()
    lo, hi = pts.min(0).values, pts.max(0).values
    center = (lo + hi) / 2
    half_height = float(hi[1] - lo[1]) / 2
    radius = float(torch.hypot(pts[:, 0] - center[0], pts[:, 2] - center[2]).max())
    tan_x = math.tan(math.radians(fov_deg) / 2)
    tan_y = tan_x * h / w
    distance = radius + margin * max(half_height / tan_y, radius / tan_x)
    return Framing(center.to(points.dtype), distance)


def yaw_matrix(yaw_deg: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Rotation by ``yaw_deg`` about ``+y`` (right-hand rule), shape ``(3, 3)``.

    Example:
        >>> yaw_matrix(90.0) @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # left -> camera
        tensor([ 0.,  0., -1.], dtype=torch.float64)
    """
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    c, s = round(c, 15), round(s, 15)  # exact zeros at multiples of 90 degrees
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=dtype)


def place_in_view(vertices: torch.Tensor, framing: Framing, yaw_deg: float) -> torch.Tensor:
    """Turn vertices ``(..., V, 3)`` about the framing axis and move them in front of the camera."""
    rot = yaw_matrix(yaw_deg, vertices.dtype).to(vertices.device)
    center = framing.center.to(vertices)
    offset = torch.tensor([0.0, 0.0, framing.distance], dtype=vertices.dtype,
                          device=vertices.device)
    return (vertices - center) @ rot.T + offset


def render_views(
    template_or_vertices: Template | torch.Tensor,
    faces: torch.Tensor | None = None,
    colors: ColorLike | None = None,
    views: Sequence[str | float] = ("front", "side", "back"),
    size: tuple[int, int] = DEFAULT_VIEW_SIZE,
    *,
    fov_deg: float = DEFAULT_FOV_DEG,
    framing: Framing | None = None,
    background: ColorLike | None = None,
) -> list[np.ndarray]:
    """Render a mesh from several automatically framed views.

    Args:
        template_or_vertices: A :class:`~torchcap.rig.template.Template` (its rest
            mesh, faces and vertex colours) or vertices ``(V, 3)`` in a frame with
            ``+y`` down (body frame or camera frame).
        faces: Triangles ``(F, 3)``; required with vertices, ignored for a template.
        colors: Per-vertex ``(V, 3)`` or one ``(3,)`` colour; default: the
            template's vertex colours, else the shading default.
        views: View names from :data:`VIEW_YAW_DEG` or yaw angles in degrees.
        size: ``(W, H)`` of each image, pixels.
        fov_deg: Horizontal field of view, degrees.
        framing: Camera placement; default :func:`compute_framing` of the vertices.
        background: Background colour or image, as for
            :func:`~torchcap.render.shading.shade`.

    Returns:
        One RGB ``uint8`` image ``(H, W, 3)`` per view.

    Raises:
        ShapeError: If inputs are malformed or a view name is unknown.
    """
    if isinstance(template_or_vertices, Template):
        vertices = template_or_vertices.vertices
        faces = template_or_vertices.faces
        if colors is None:
            colors = template_or_vertices.vertex_colors
    else:
        vertices = torch.as_tensor(template_or_vertices)
        if faces is None:
            raise ShapeError("render_views needs faces when given vertices")
    if vertices.dim() != 2 or vertices.shape[-1] != 3:
        raise ShapeError(f"vertices must have shape (V, 3), got {tuple(vertices.shape)}")
    vertices = vertices.detach()
    if not vertices.is_floating_point():
        vertices = vertices.to(torch.get_default_dtype())
    faces = torch.as_tensor(faces)
    w, h = _check_size(size)
    camera = Camera.from_fov(w, h, fov_deg)
    if framing is None:
        framing = compute_framing(vertices, (w, h), fov_deg)
    images = []
    for view in views:
        verts_cam = place_in_view(vertices, framing, _yaw(view))
        image, _ = render_mesh(verts_cam, faces, camera, colors, background=background)
        images.append(to_uint8(image))
    return images


def _yaw(view: str | float) -> float:
    if isinstance(view, str):
        try:
            return VIEW_YAW_DEG[view]
        except KeyError:
            raise ShapeError(f"unknown view {view!r}; use one of {', '.join(VIEW_YAW_DEG)} "
                             "or a yaw angle in degrees") from None
    if isinstance(view, (int, float)) and math.isfinite(view):
        return float(view)
    raise ShapeError(f"view must be a name or a yaw angle in degrees, got {view!r}")


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ShapeError(f"size must be (W, H) in pixels, got {size!r}") from None
    if w <= 0 or h <= 0 or (w, h) != tuple(size):
        raise ShapeError(f"size must be two positive integers (W, H), got {size!r}")
    return w, h


def contact_sheet(
    images: Sequence[ImageLike | None],
    cols: int,
    labels: Sequence[str | None] | None = None,
    *,
    gap: int = SHEET_GAP_PX,
    background: tuple[int, int, int] = SHEET_BACKGROUND,
) -> np.ndarray:
    """Tile images into a grid with small text labels.

    Cells are as large as the largest image; smaller images sit in the top-left
    corner of their cell. ``None`` leaves a cell blank (e.g. to start a new row).
    The sheet is ``rows * cell_h + (rows + 1) * gap`` by
    ``cols * cell_w + (cols + 1) * gap`` pixels with ``rows = ceil(len(images) / cols)``.

    Args:
        images: RGB images ``(H, W, 3)`` (``uint8`` or float ``[0, 1]``) or ``None``.
        cols: Number of columns, ``>= 1``.
        labels: Optional label per image (``None`` or ``""`` for none), drawn at
            the top-left of the cell with ``cv2.putText``.
        gap: Pixels between cells and around the border.
        background: RGB of gaps and blank cells.

    Returns:
        The sheet, RGB ``uint8`` ``(H_sheet, W_sheet, 3)``.

    Raises:
        ShapeError: If there are no images, ``cols < 1`` or the label count differs.

    Example:
        >>> import numpy as np
        >>> tiles = [np.zeros((10, 20, 3), np.uint8)] * 3
        >>> contact_sheet(tiles, cols=2, gap=1).shape
        (23, 43, 3)
    """
    if not isinstance(cols, int) or cols < 1:
        raise ShapeError(f"cols must be a positive int, got {cols!r}")
    tiles = [None if im is None else to_uint8(im) for im in images]
    present = [t for t in tiles if t is not None]
    if not present:
        raise ShapeError("contact_sheet needs at least one image")
    if labels is not None and len(labels) != len(tiles):
        raise ShapeError(f"got {len(labels)} labels for {len(tiles)} images")
    if not (isinstance(gap, int) and gap >= 0):
        raise ShapeError(f"gap must be a non-negative int, got {gap!r}")
    cell_h = max(t.shape[0] for t in present)
    cell_w = max(t.shape[1] for t in present)
    rows = math.ceil(len(tiles) / cols)
    sheet = np.empty((rows * cell_h + (rows + 1) * gap, cols * cell_w + (cols + 1) * gap, 3),
                     dtype=np.uint8)
    sheet[:] = np.asarray(background, dtype=np.uint8)
    scale = max(_LABEL_MIN_SCALE, cell_h * _LABEL_SCALE_PER_PX)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        y0, x0 = gap + r * (cell_h + gap), gap + c * (cell_w + gap)
        if tile is not None:
            sheet[y0:y0 + tile.shape[0], x0:x0 + tile.shape[1]] = tile
        label = labels[i] if labels is not None else None
        if label:
            _put_label(sheet, str(label), x0, y0, scale)
    return sheet


def _put_label(sheet: np.ndarray, text: str, x0: int, y0: int, scale: float) -> None:
    thickness = max(1, round(scale * 2))
    (_, text_h), _ = cv2.getTextSize(text, _LABEL_FONT, scale, thickness)
    org = (x0 + _LABEL_MARGIN_PX, y0 + _LABEL_MARGIN_PX + text_h)
    outline = thickness + 2  # a light halo keeps the text readable on any render
    cv2.putText(sheet, text, org, _LABEL_FONT, scale, _LABEL_OUTLINE, outline, cv2.LINE_AA)
    cv2.putText(sheet, text, org, _LABEL_FONT, scale, _LABEL_COLOR, thickness, cv2.LINE_AA)


def save_png(path: str | os.PathLike[str], image: ImageLike) -> Path:
    """Write an RGB image as PNG atomically (temporary ``.png`` beside it, then rename).

    Args:
        path: Destination ending in ``.png``; parent folders are created.
        image: RGB ``(H, W, 3)``, ``uint8`` or float ``[0, 1]``.

    Returns:
        The path written.

    Raises:
        TorchcapError: If the suffix is not ``.png`` or OpenCV cannot write the file.
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise TorchcapError(f"{target}: PNG output needs a .png suffix")
    bgr = cv2.cvtColor(np.ascontiguousarray(to_uint8(image)), cv2.COLOR_RGB2BGR)
    with atomic_path(target) as tmp:
        if not cv2.imwrite(str(tmp), bgr):
            raise TorchcapError(f"{target}: OpenCV could not write the PNG; check the folder")
    return target
