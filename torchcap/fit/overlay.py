"""The fit overlay video: the posed template and its skeleton drawn over the input frames.

Per frame the template is skinned with that frame's parameters
(:meth:`~torchcap.rig.template.Template.pose`), rasterised with
:func:`~torchcap.render.rasterize` inside the bounding box of its projection
(so a 1080p frame costs about what the person covers), Lambert-shaded
(:func:`~torchcap.render.shade`) and alpha-blended over the frame
(:func:`~torchcap.render.overlay`). The skeleton's projected joints and bones
are drawn on top with OpenCV, bones in the actor's side colours of
``torchcap detect`` (left orange, right blue, centre white). The rasteriser
ignores lens distortion; the skeleton is projected with it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.detect.overlay import draw_bones
from torchcap.errors import ShapeError
from torchcap.io.video import open_video_writer
from torchcap.media.sources import FrameSource
from torchcap.render import overlay, projected_box, rasterize, shade
from torchcap.rig.joints import JOINT_NAMES, NUM_PARAMS
from torchcap.rig.template import Template

if TYPE_CHECKING:
    from torchcap.silhouette.masks import CroppedMasks

OVERLAY_ALPHA = 0.5
"""Opacity of the rendered template over the frame."""

POSE_CHUNK = 32
"""Frames skinned per call (bounds memory on long videos)."""

_JOINT_COLOUR = (40, 230, 40)  # BGR


def render_template_over(frame: np.ndarray, verts: torch.Tensor, faces: torch.Tensor,
                         camera: Camera, colors: torch.Tensor | None = None,
                         alpha: float = OVERLAY_ALPHA, *,
                         normals: torch.Tensor | None = None,
                         coverage: CroppedMasks | None = None) -> np.ndarray:
    """Blend the shaded mesh over a BGR frame (in place) and return the frame.

    Args:
        frame: ``(H, W, 3)`` BGR uint8, the camera's size.
        verts: Camera-frame vertices ``(V, 3)``.
        faces: Triangles ``(F, 3)``.
        camera: The camera.
        colors: Optional per-vertex RGB ``(V, 3)`` in ``[0, 1]``.
        alpha: Opacity of the render.
        normals: Optional unit vertex normals ``(V, 3)`` (default: from the mesh).
        coverage: Receives the mesh's coverage of the frame (the model mask ``M``
            of the silhouette stage), one entry per call.

    Returns:
        ``frame``.
    """
    box = projected_box(verts, camera)
    if box is None:
        if coverage is not None:
            coverage.add(None, None)
        return frame
    x0, y0, x1, y1 = box
    sub = camera.crop(box)
    frags = rasterize(verts, faces, sub)
    if coverage is not None:
        coverage.add(box, frags.mask.detach().cpu().numpy())
    if not bool(frags.mask.any()):
        return frame
    crop = frame[y0:y1, x0:x1]
    rgb = shade(frags, verts, faces, colors, normals=normals, background=(0.0, 0.0, 0.0))
    bgr = rgb.flip(-1)
    blended = overlay(crop, bgr, frags.mask, alpha)
    out = (blended * 255.0).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
    frame[y0:y1, x0:x1] = out
    return frame


def draw_skeleton(frame: np.ndarray, joints2d: np.ndarray, label: str | None = None
                  ) -> np.ndarray:
    """Draw projected joints and bones on a BGR frame (in place) and return it.

    Args:
        frame: ``(H, W, 3)`` BGR uint8.
        joints2d: ``(16, 2)`` pixels; non-finite joints are skipped.
        label: Header text (e.g. the frame index), or ``None``.

    Returns:
        ``frame``.
    """
    h = frame.shape[0]
    unit = max(1.0, h / 540.0)
    thick = max(1, round(2 * unit))
    radius = max(2, round(3 * unit))
    draw_bones(frame, joints2d, [_JOINT_COLOUR] * len(JOINT_NAMES), thick, radius)
    if label:
        org = (round(10 * unit), round(24 * unit))
        font = 0.6 * unit
        cv2.putText(frame, label, org, cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), thick + 2,
                    cv2.LINE_AA)
        cv2.putText(frame, label, org, cv2.FONT_HERSHEY_SIMPLEX, font, (255, 255, 255), thick,
                    cv2.LINE_AA)
    return frame


def write_fit_overlay(
    path: str | os.PathLike[str],
    frames: FrameSource,
    template: Template,
    params: torch.Tensor,
    camera: Camera,
    fps: float,
    progress: Callable[[int, int], None] | None = None,
    *,
    valid: np.ndarray | None = None,
    coverage: CroppedMasks | None = None,
) -> int:
    """Write the overlay video (mp4v codec) atomically.

    Frames beyond ``len(params)`` are not written; if the source has fewer
    frames, the video ends with it.

    Args:
        path: Output file (``.mp4``).
        frames: The input frames (read once), the camera's size.
        template: The actor template.
        params: Pose parameters ``(N, 33)``, camera frame.
        camera: The camera.
        fps: Frame rate of the video.
        progress: Called as ``progress(done, total)`` after each frame.
        valid: Optional ``(N,)`` bool; frames where it is False are labelled
            ``no detection``.
        coverage: Receives every written frame's model mask ``M`` (see
            :func:`~torchcap.silhouette.stage.model_masks`, ``given``).

    Returns:
        The number of frames written.

    Raises:
        ShapeError: If ``params`` is not ``(N, 33)`` or the frame size differs from the camera's.
        InputFileError: If OpenCV cannot write the file.
    """
    if not isinstance(params, torch.Tensor) or params.dim() != 2 \
            or params.shape[1] != NUM_PARAMS:
        shape = tuple(params.shape) if isinstance(params, torch.Tensor) else type(params).__name__
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}), got {shape}")
    if (frames.width, frames.height) != (camera.width, camera.height):
        raise ShapeError(f"frames are {frames.width}x{frames.height} but the camera is "
                         f"{camera.width}x{camera.height}")
    n = int(params.shape[0])
    dtype = template.vertices.dtype
    faces = template.faces
    colors = template.vertex_colors
    written = 0
    with open_video_writer(path, camera.width, camera.height, fps) as writer:
        verts_chunk: torch.Tensor | None = None
        normals_chunk: torch.Tensor | None = None
        joints_chunk: np.ndarray | None = None
        for i, frame in enumerate(frames):
            if i >= n:
                break
            c = i % POSE_CHUNK
            if c == 0:
                chunk = params[i : i + POSE_CHUNK].to(dtype)
                with torch.no_grad():
                    verts_chunk, normals_chunk = template.pose_with_normals(chunk)
                    joints = template.skeleton(chunk).joints
                    joints_chunk = camera.project(joints.to(camera.K.dtype)).cpu().numpy()
            assert verts_chunk is not None and normals_chunk is not None
            assert joints_chunk is not None
            out = np.ascontiguousarray(frame.copy())
            with torch.no_grad():
                render_template_over(out, verts_chunk[c], faces, camera, colors,
                                     normals=normals_chunk[c], coverage=coverage)
            note = "" if valid is None or bool(valid[i]) else "  no detection"
            draw_skeleton(out, joints_chunk[c], f"frame {i}{note}")
            writer.write(out)
            written += 1
            if progress is not None:
                progress(written, n)
    return written
