"""The model render service: the fitted template posed, projected and rasterised once per frame.

Every per-frame consumer of a fit (the overlay video, the silhouette stage's
model mask ``M`` and skeleton mask ``R``, the refinement stages' boundary
vertices and depth) reads the same :class:`ModelView` of a frame, so the
template is skinned and rasterised once per frame and pose:

* :class:`ModelRenderer` holds the template, the camera and the poses
  ``(N, 33)``; :meth:`ModelRenderer.view` poses :data:`POSE_CHUNK` frames at a
  time (skinned vertices, normals, joints and their projections) and keeps
  the views of the current chunk, so consumers of one pass over the frames
  share them; only the latest view's rasterisation is kept (a 1080p crop's
  fragments take ~12 MB);
* :class:`ModelView` rasterises its frame on first use of
  :attr:`ModelView.fragments`, inside the pixel box of the projection
  (:func:`~torchcap.render.rasterize.projected_box`), and gives the face ids,
  depth, barycentrics and coverage of that box, the full-frame mask
  (:meth:`ModelView.mask`) and the mesh's outline vertices
  (:meth:`ModelView.boundary`).

:attr:`ModelRenderer.rasterised` counts the rasterisations, so a pass can show
that it renders each frame once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.errors import ShapeError
from torchcap.geometry.mesh import vertex_normals
from torchcap.render.rasterize import DEFAULT_NEAR, Fragments, projected_box, rasterize
from torchcap.render.silhouette import BoundaryVertices, boundary_vertices
from torchcap.rig.joints import NUM_PARAMS
from torchcap.rig.template import Template

POSE_CHUNK = 32
"""Frames skinned per call (bounds memory on long videos)."""

Box = tuple[int, int, int, int]
"""Pixel box ``(x0, y0, x1, y1)``, end exclusive."""


@dataclass
class ModelView:
    """The posed template in one frame (camera frame), rasterised lazily in its box.

    Attributes:
        index: The frame.
        vertices: Skinned vertices ``(V, 3)``, the template's dtype.
        normals: Unit vertex normals ``(V, 3)``, or ``None`` when the renderer
            was asked for none.
        joints: Joint positions ``(16, 3)``, the camera's dtype.
        joints2d: Projected joints ``(16, 2)``, pixels (with lens distortion).
        faces: The template's triangles ``(F, 3)``.
        camera: The camera.
        renderer: The service that made the view (counts rasterisations).
    """

    index: int
    vertices: torch.Tensor
    normals: torch.Tensor | None
    joints: torch.Tensor
    joints2d: torch.Tensor
    faces: torch.Tensor
    camera: Camera
    renderer: ModelRenderer | None = None
    _done: bool = field(default=False, repr=False)
    _box: Box | None = field(default=None, repr=False)
    _frags: Fragments | None = field(default=None, repr=False)

    def _render(self) -> None:
        if self._done:
            return
        self._done = True
        box = projected_box(self.vertices, self.camera, near=DEFAULT_NEAR)
        if box is None:
            return
        self._box = box
        with torch.no_grad():
            self._frags = rasterize(self.vertices, self.faces, self.camera.crop(box))
        if self.renderer is not None:
            self.renderer.rasterised += 1

    @property
    def box(self) -> Box | None:
        """The pixel box rasterised, or ``None`` when the mesh is behind the camera or outside."""
        self._render()
        return self._box

    @property
    def fragments(self) -> Fragments | None:
        """The rasterisation of :attr:`box` (``(h, w)`` maps), or ``None`` without a box."""
        self._render()
        return self._frags

    def release(self) -> None:
        """Drop the rasterisation (it is made again, and counted, if asked for once more)."""
        self._done, self._box, self._frags = False, None, None

    def mask(self) -> np.ndarray:
        """The model mask ``M``: coverage of the full frame, bool ``(H, W)``."""
        out = np.zeros((self.camera.height, self.camera.width), dtype=bool)
        frags, box = self.fragments, self._box
        if frags is None or box is None:
            return out
        x0, y0, x1, y1 = box
        out[y0:y1, x0:x1] = frags.mask.detach().cpu().numpy()
        return out

    def boundary(self) -> BoundaryVertices | None:
        """The visible outline vertices, full-frame pixels; ``None`` when nothing is rasterised.

        :func:`~torchcap.render.silhouette.boundary_vertices` on this view's
        rasterisation (no second one), its pixels moved from the box to the frame.
        """
        frags, box = self.fragments, self._box
        if frags is None or box is None:
            return None
        b = boundary_vertices(self.vertices, self.faces, self.camera.crop(box), fragments=frags)
        offset = torch.tensor([box[0], box[1]], dtype=b.pixels.dtype, device=b.pixels.device)
        return BoundaryVertices(indices=b.indices, pixels=b.pixels + offset, normals=b.normals)


class ModelRenderer:
    """Views of the template posed by ``params`` in every frame (module doc).

    Args:
        template: The actor template.
        camera: The camera (views and masks have its size).
        params: Pose parameters ``(N, 33)``, camera frame.
        normals: Skin the vertex normals too (for shading; masks, depth and
            outlines do not need them, and skinning them costs ~25x the vertices).
        vertices: Optional ``(N, V, 3)`` camera-frame vertices that replace the
            skinned template (the surface stage's deformed surface); the joints
            still come from ``params``, and the normals from the mesh.

    Raises:
        ShapeError: If ``params`` is not ``(N, 33)`` or not finite, or ``vertices``
            does not match.
    """

    def __init__(self, template: Template, camera: Camera,
                 params: torch.Tensor | np.ndarray, *, normals: bool = True,
                 vertices: torch.Tensor | np.ndarray | None = None) -> None:
        p = params if isinstance(params, torch.Tensor) else torch.as_tensor(np.asarray(params))
        if p.dim() != 2 or p.shape[1] != NUM_PARAMS:
            raise ShapeError(f"params must have shape (N, {NUM_PARAMS}), got {tuple(p.shape)}")
        if not bool(torch.isfinite(p).all()):
            frame = int(torch.nonzero(~torch.isfinite(p).all(1))[0, 0])
            raise ShapeError(f"params of frame {frame} are not finite (NaN or inf); fix the motion")
        self.template, self.camera, self.params = template, camera, p.detach()
        self.surface = None
        if vertices is not None:
            v = torch.as_tensor(np.asarray(vertices))
            if v.shape != (p.shape[0], template.num_vertices, 3):
                raise ShapeError(f"vertices must have shape ({p.shape[0]}, "
                                 f"{template.num_vertices}, 3), got {tuple(v.shape)}")
            self.surface = v
        self.normals = normals
        self.rasterised = 0
        """Rasterisations so far (one per frame and pose when consumers share the views)."""
        self._start = -1
        self._views: list[ModelView] = []
        self._current: ModelView | None = None

    def __len__(self) -> int:
        return int(self.params.shape[0])

    def view(self, i: int) -> ModelView:
        """The view of frame ``i``; frames are posed :data:`POSE_CHUNK` at a time.

        Raises:
            IndexError: If ``i`` is outside ``0 .. N - 1``.
        """
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} is outside the {len(self)} posed frames")
        start = i - i % POSE_CHUNK
        if start != self._start:
            self._pose(start)
        view = self._views[i - start]
        if self._current is not None and self._current is not view:
            self._current.release()  # one frame's rasterisation alive at a time
        self._current = view
        return view

    def _pose(self, start: int) -> None:
        t = self.template
        chunk = self.params[start : start + POSE_CHUNK].to(t.vertices.dtype)
        with torch.no_grad():
            if self.surface is not None:
                verts = self.surface[start : start + POSE_CHUNK].to(t.vertices.dtype)
                normals = vertex_normals(verts, t.faces) if self.normals else None
            elif self.normals:
                verts, normals = t.pose_with_normals(chunk)
            else:
                verts, normals = t.pose(chunk), None
            joints = t.skeleton(chunk).joints.to(self.camera.K.dtype)
            joints2d = self.camera.project(joints)
        self._start = start
        self._views = [ModelView(start + c, verts[c], None if normals is None else normals[c],
                                 joints[c], joints2d[c],
                                 t.faces, self.camera, self)
                       for c in range(int(chunk.shape[0]))]


__all__ = ["POSE_CHUNK", "ModelRenderer", "ModelView"]
