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

import contextlib
import os
from collections.abc import Callable, Iterable

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.detect.overlay import draw_bones
from torchcap.detect.tracker import NOT_FOUND, TRACKED
from torchcap.errors import ShapeError
from torchcap.fit.state import OVERLAY_NAME, FitState
from torchcap.io.video import open_video_writer
from torchcap.render import Fragments, overlay, projected_box, rasterize, shade
from torchcap.render.model import ModelRenderer, ModelView
from torchcap.rig.joints import JOINT_NAMES, NUM_PARAMS
from torchcap.rig.template import Template

OVERLAY_ALPHA = 0.5
"""Opacity of the rendered template over the frame."""

_JOINT_COLOUR = (40, 230, 40)  # BGR


def render_template_over(frame: np.ndarray, verts: torch.Tensor, faces: torch.Tensor,
                         camera: Camera, colors: torch.Tensor | None = None,
                         alpha: float = OVERLAY_ALPHA, *,
                         normals: torch.Tensor | None = None) -> np.ndarray:
    """Blend the shaded mesh over a BGR frame (in place) and return the frame.

    Args:
        frame: ``(H, W, 3)`` BGR uint8, the camera's size.
        verts: Camera-frame vertices ``(V, 3)``.
        faces: Triangles ``(F, 3)``.
        camera: The camera.
        colors: Optional per-vertex RGB ``(V, 3)`` in ``[0, 1]``.
        alpha: Opacity of the render.
        normals: Optional unit vertex normals ``(V, 3)`` (default: from the mesh).

    Returns:
        ``frame``.
    """
    box = projected_box(verts, camera)
    if box is None:
        return frame
    return blend_fragments(frame, box, rasterize(verts, faces, camera.crop(box)), verts, faces,
                           colors, alpha, normals=normals)


def blend_fragments(frame: np.ndarray, box: tuple[int, int, int, int], frags: Fragments,
                    verts: torch.Tensor, faces: torch.Tensor, colors: torch.Tensor | None = None,
                    alpha: float = OVERLAY_ALPHA, *,
                    normals: torch.Tensor | None = None) -> np.ndarray:
    """Shade a rasterisation of the pixels ``box`` and blend it over a BGR frame (in place).

    Draws only: the fragments come from the model render service
    (:class:`~torchcap.render.model.ModelView`) or :func:`render_template_over`.

    Args:
        frame: ``(H, W, 3)`` BGR uint8.
        box: ``(x0, y0, x1, y1)`` of the fragments in the frame.
        frags: The rasterisation of ``box`` (``(y1 - y0, x1 - x0)`` maps).
        verts: Camera-frame vertices ``(V, 3)``.
        faces: Triangles ``(F, 3)``.
        colors: Optional per-vertex RGB ``(V, 3)`` in ``[0, 1]``.
        alpha: Opacity of the render.
        normals: Optional unit vertex normals ``(V, 3)``.

    Returns:
        ``frame``.
    """
    if not bool(frags.mask.any()):
        return frame
    x0, y0, x1, y1 = box
    crop = frame[y0:y1, x0:x1]
    with torch.no_grad():
        rgb = shade(frags, verts, faces, colors, normals=normals, background=(0.0, 0.0, 0.0))
        blended = overlay(crop, rgb.flip(-1), frags.mask, alpha)
    out = (blended * 255.0).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
    frame[y0:y1, x0:x1] = out
    return frame


def draw_view(frame: np.ndarray, view: ModelView, colors: torch.Tensor | None = None,
              label: str | None = None) -> np.ndarray:
    """The overlay frame: a copy of ``frame`` with the view's shaded template and skeleton.

    Args:
        frame: ``(H, W, 3)`` BGR uint8 (not modified).
        view: The frame's :class:`~torchcap.render.model.ModelView`.
        colors: Optional per-vertex RGB ``(V, 3)`` in ``[0, 1]``.
        label: Header text, or ``None``.

    Returns:
        The drawn frame.
    """
    out = np.ascontiguousarray(frame.copy())
    frags, box = view.fragments, view.box
    if frags is not None and box is not None:
        blend_fragments(out, box, frags, view.vertices, view.faces, colors, normals=view.normals)
    return draw_skeleton(out, view.joints2d.cpu().numpy(), label)


def check_frame(i: int, frame: np.ndarray, camera: Camera) -> None:
    """Raise unless frame ``i`` has the camera's size.

    Raises:
        ShapeError: Naming the frame and both sizes.
    """
    if frame.shape[:2] != (camera.height, camera.width):
        raise ShapeError(f"frame {i} is {frame.shape[1]}x{frame.shape[0]} but the camera is "
                         f"{camera.width}x{camera.height}")


def frame_label(i: int, valid: np.ndarray | None, reasons: np.ndarray | None = None) -> str:
    """The overlay's header of frame ``i``: its index, and why the subject is missing.

    ``no detection`` where not valid, or the detections' reason when it is more than
    that (``occluded``, ``rejected identity``).
    """
    if valid is None or bool(valid[i]):
        return f"frame {i}"
    reason = str(reasons[i]) if reasons is not None and i < len(reasons) else NOT_FOUND
    note = "no detection" if reason in (NOT_FOUND, TRACKED) else reason.replace("_", " ")
    return f"frame {i}  {note}"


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
    frames: Iterable[np.ndarray],
    template: Template,
    params: torch.Tensor,
    camera: Camera,
    fps: float,
    progress: Callable[[int, int], None] | None = None,
    *,
    valid: np.ndarray | None = None,
) -> int:
    """Write the overlay video (mp4v codec) atomically, rendering through a :class:`ModelRenderer`.

    ``torchcap fit`` draws the same frames inside its frame passes
    (:mod:`torchcap.fit.stages`), from views it shares with the other stages.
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

    Returns:
        The number of frames written.

    Raises:
        ShapeError: If ``params`` is not ``(N, 33)`` or a frame's size differs from the camera's.
        InputFileError: If OpenCV cannot write the file.
    """
    if not isinstance(params, torch.Tensor) or params.dim() != 2 \
            or params.shape[1] != NUM_PARAMS:
        shape = tuple(params.shape) if isinstance(params, torch.Tensor) else type(params).__name__
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}), got {shape}")
    width, height = getattr(frames, "width", None), getattr(frames, "height", None)
    if width is not None and (width, height) != (camera.width, camera.height):
        raise ShapeError(f"frames are {width}x{height} but the camera is "
                         f"{camera.width}x{camera.height}")
    renderer = ModelRenderer(template, camera, params)
    n = len(renderer)
    written = 0
    with open_video_writer(path, camera.width, camera.height, fps) as writer:
        for i, frame in enumerate(frames):
            if i >= n:
                break
            check_frame(i, frame, camera)
            writer.write(draw_view(frame, renderer.view(i), template.vertex_colors,
                                   frame_label(i, valid)))
            written += 1
            if progress is not None:
                progress(written, n)
    return written


class OverlayConsumer:
    """``overlay.mp4``: the shaded template and skeleton of each frame's view, drawn."""

    label = "overlay"
    needs_normals = True

    def __init__(self, state: FitState) -> None:
        self.state = state
        self.path = state.out.claim(OVERLAY_NAME)
        assert state.template is not None
        self.colors = state.template.vertex_colors
        self._reasons: np.ndarray | None = None  # the detections' per-frame reasons

    def open(self, stack: contextlib.ExitStack) -> None:
        """Open the video writer."""
        cam = self.state.camera
        self.writer = stack.enter_context(open_video_writer(self.path, cam.width, cam.height,
                                                            self.state.fps))

    def needs_view(self, i: int) -> bool:
        """Every frame is drawn."""
        return True

    def add(self, i: int, frame: np.ndarray, view: ModelView | None) -> None:
        """Draw frame ``i``."""
        assert view is not None
        check_frame(i, frame, self.state.camera)
        det = self.state.detections
        if self._reasons is None and det is not None:
            self._reasons = det.reasons()
        self.writer.write(draw_view(frame, view, self.colors,
                                    frame_label(i, self.state.valid, self._reasons)))

    def finish(self, state: FitState, count: int) -> None:
        """List the file (the writer closes with the pass)."""
        state.files.append(state.out.file(OVERLAY_NAME))
