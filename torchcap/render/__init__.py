"""Rendering: a vectorised torch rasteriser, Lambert shading and contact sheets."""

from torchcap.render.contact_sheet import (
    Framing,
    compute_framing,
    contact_sheet,
    place_in_view,
    render_views,
    save_png,
)
from torchcap.render.rasterize import Fragments, coverage_depth, projected_box, rasterize
from torchcap.render.shading import as_float_image, overlay, render_mesh, shade, to_uint8
from torchcap.render.silhouette import (
    BoundaryVertices,
    boundary_vertices,
    contour_generator,
    projection_normals,
    skeleton_mask,
)

__all__ = [
    "BoundaryVertices",
    "Fragments",
    "Framing",
    "as_float_image",
    "boundary_vertices",
    "compute_framing",
    "contact_sheet",
    "contour_generator",
    "coverage_depth",
    "overlay",
    "place_in_view",
    "projected_box",
    "projection_normals",
    "rasterize",
    "render_mesh",
    "render_views",
    "save_png",
    "shade",
    "skeleton_mask",
    "to_uint8",
]
