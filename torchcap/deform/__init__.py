"""The embedded deformation graph: construction on a mesh and the reusable torch module."""

from torchcap.deform.graph import GraphData, build_graph, geodesic_distances
from torchcap.deform.module import DeformationGraph

__all__ = ["DeformationGraph", "GraphData", "build_graph", "geodesic_distances"]
