"""Template acquisition from an orbit video (``torchcap template build``)."""

from torchcap.scan.colour import vertex_colours
from torchcap.scan.hull import Hull, carve, consensus_tolerance_for, flag_inconsistent
from torchcap.scan.mesh import hull_mesh, is_closed_mesh

__all__ = [
    "Hull",
    "carve",
    "consensus_tolerance_for",
    "flag_inconsistent",
    "hull_mesh",
    "is_closed_mesh",
    "vertex_colours",
]
