"""Building an embedded deformation graph on a mesh: nodes, edges, geodesic radii, weights.

:func:`build_graph` follows MonoPerfCap (section 6):

1. **Nodes.** ``placement="sample"`` (the default) spreads them evenly: farthest-point
   sampling of the mesh vertices, starting at the vertex nearest the centroid.
   ``placement="decimate"`` decimates the mesh with fast-simplification to about
   ``num_nodes`` vertices and snaps each to its nearest mesh vertex (merging nodes
   that snap to the same one). Quadric decimation keeps detail where the shape
   curves and leaves long thin triangles along the limbs: on the default template
   at 1000 nodes its graph edges are 0.048 m long at the median but 0.150 m at the
   95th percentile and 0.389 m at most, against 0.046 / 0.078 / 0.192 m sampled.
   A connected component of the mesh that keeps no node gets one, at its vertex
   nearest its centroid. A mesh with at most ``num_nodes`` vertices in faces uses
   every such vertex as a node.
2. **Edges.** Sampled: nodes whose geodesic Voronoi cells on the mesh touch (a mesh
   edge joins a vertex nearest one to a vertex nearest the other). Decimated: the
   decimated mesh's edges between distinct nodes. Both follow the surface, and each
   edge appears in both directions.
3. **Geodesic distances.** Dijkstra over the mesh's edges (edge length weights), from
   every node, up to :data:`REACH` times its longest graph edge. Geodesics follow
   the surface, so the inner arm is far from the torso and one leg from the other even
   where they nearly touch.
4. **Radius.** ``r_i``: the largest geodesic distance from node ``i`` to the nodes it
   is joined to (an isolated node: to the farthest vertex of its component).
5. **Weights.** ``b_{v,i} = exp(-d(v, i)^2 / (2 r_i^2))`` over the nodes within reach,
   the ``max_influences`` largest kept and normalised to sum 1. A vertex with no node
   within reach takes its geodesically nearest node with weight 1, and a vertex in no
   face its nearest node in space; so every vertex has at least one node.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from torchcap.errors import ShapeError

REACH = 3.0
"""Geodesic search limit of a node, as a multiple of its longest graph edge (a weight
``exp(-d^2 / 2 r^2)`` at that distance is below 1 % of the node's own)."""

_CHUNK = 128  # Dijkstra sources per call (bounds the (chunk, V) distance block)


class GraphData(NamedTuple):
    """A deformation graph over a mesh of ``V`` vertices (all numpy, float64 / int64).

    Attributes:
        node_vertex: ``(M,)`` the mesh vertex each node sits on.
        nodes: ``(M, 3)`` their positions (metres).
        edges: ``(E, 2)`` directed edges ``(i, j)``; each undirected edge appears twice.
        radius: ``(M,)`` geodesic radius of influence of each node (metres).
        neighbours: ``(V, K)`` the nodes influencing each vertex, distinct within a row
            (zero-weight slots name other nodes).
        weights: ``(V, K)`` their weights: non-negative, rows summing to 1 (unused slots 0).
    """

    node_vertex: np.ndarray
    nodes: np.ndarray
    edges: np.ndarray
    radius: np.ndarray
    neighbours: np.ndarray
    weights: np.ndarray


def _as_mesh(vertices: object, faces: object) -> tuple[np.ndarray, np.ndarray]:
    v = (vertices.detach().cpu().double().numpy() if isinstance(vertices, torch.Tensor)
         else np.asarray(vertices, dtype=np.float64))
    f = (faces.detach().cpu().numpy() if isinstance(faces, torch.Tensor) else np.asarray(faces))
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 1:
        raise ShapeError(f"vertices must have shape (V, 3) with V > 0, got {v.shape}")
    if not np.isfinite(v).all():
        raise ShapeError("vertices must be finite; the mesh has NaN or inf positions")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or not np.issubdtype(f.dtype, np.integer):
        raise ShapeError(f"faces must be an integer array of shape (F, 3) with F > 0, got "
                         f"{f.shape} {f.dtype}")
    if int(f.min()) < 0 or int(f.max()) >= v.shape[0]:
        raise ShapeError(f"faces index vertices outside [0, {v.shape[0]}): "
                         f"[{int(f.min())}, {int(f.max())}]")
    return v, f.astype(np.int64)


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(E, 2)``, ``i < j``, of triangles ``(F, 3)``, none degenerate."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    return np.unique(e, axis=0)


def edge_graph(vertices: np.ndarray, edges: np.ndarray):  # -> scipy.sparse.csr_matrix
    """The symmetric sparse graph of ``edges`` weighted by their lengths, ``(V, V)``."""
    from scipy.sparse import coo_matrix

    n = vertices.shape[0]
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    length = np.maximum(length, 1e-12)  # coincident vertices stay joined
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    return coo_matrix((np.concatenate([length, length]), (rows, cols)), shape=(n, n)).tocsr()


def geodesic_distances(vertices: object, faces: object, sources: np.ndarray,
                       limit: float = math.inf) -> np.ndarray:
    """Geodesic distances ``(S, V)`` from mesh vertices ``sources (S,)``: Dijkstra over edges.

    Distances beyond ``limit`` (and to other components) are ``inf``.
    """
    from scipy.sparse.csgraph import dijkstra

    v, f = _as_mesh(vertices, faces)
    graph = edge_graph(v, mesh_edges(f))
    return np.asarray(dijkstra(graph, directed=False, indices=np.asarray(sources), limit=limit))


def _decimated_nodes(v: np.ndarray, f: np.ndarray, used: np.ndarray,
                     num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Node vertices ``(M,)`` and undirected node edges ``(E, 2)`` (node indices)."""
    if int(used.sum()) <= num_nodes:
        nodes = np.flatnonzero(used)
        remap = np.full(v.shape[0], -1)
        remap[nodes] = np.arange(nodes.size)
        return nodes, remap[mesh_edges(f)]
    import fast_simplification
    from scipy.spatial import cKDTree

    # A closed triangle mesh has about twice as many faces as vertices.
    target = min(f.shape[0], max(4, 2 * num_nodes))
    small_v, small_f = fast_simplification.simplify(v, f, target_count=target)
    used_idx = np.flatnonzero(used)
    snap = used_idx[cKDTree(v[used_idx]).query(small_v)[1]]
    nodes, inverse = np.unique(snap, return_inverse=True)
    e = inverse.reshape(-1)[mesh_edges(np.asarray(small_f, dtype=np.int64))]
    e = np.sort(e, axis=1)
    e = np.unique(e[e[:, 0] != e[:, 1]], axis=0)
    return nodes, e


def _sampled_nodes(v: np.ndarray, f: np.ndarray, used: np.ndarray, graph: object,
                   num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Farthest-point nodes ``(M,)`` and their geodesic Voronoi adjacency ``(E, 2)``."""
    from scipy.sparse.csgraph import dijkstra

    cand = np.flatnonzero(used)
    if cand.size <= num_nodes:
        return _decimated_nodes(v, f, used, num_nodes)
    pts = v[cand]
    first = int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))
    chosen = np.empty(num_nodes, np.int64)
    chosen[0] = first
    dist = np.linalg.norm(pts - pts[first], axis=1)
    for i in range(1, num_nodes):
        nxt = int(dist.argmax())
        chosen[i] = nxt
        dist = np.minimum(dist, np.linalg.norm(pts - pts[nxt], axis=1))
    nodes = cand[chosen]
    _, _, src = dijkstra(graph, directed=False, indices=nodes, min_only=True,
                         return_predecessors=True)
    label = np.full(v.shape[0], -1)
    lookup = np.full(v.shape[0], -1)
    lookup[nodes] = np.arange(nodes.size)
    reached = src >= 0
    label[reached] = lookup[src[reached]]
    e = mesh_edges(f)
    a, b = label[e[:, 0]], label[e[:, 1]]
    keep = (a != b) & (a >= 0) & (b >= 0)
    pairs = np.sort(np.stack([a[keep], b[keep]], axis=1), axis=1)
    return nodes, np.unique(pairs, axis=0) if pairs.size else np.zeros((0, 2), np.int64)


def _distinct_slots(idx: np.ndarray, used: np.ndarray, m: int) -> None:
    """Give the unused (zero-weight) slots of each row distinct nodes not used by the row.

    A row then never names a node twice, which solvers that read each node's
    parameters once per row rely on.
    """
    for row in np.flatnonzero(~used.all(1)):
        taken = set(idx[row, used[row]].tolist())
        spare = (c for c in range(m) if c not in taken)
        for slot in np.flatnonzero(~used[row]):
            idx[row, slot] = next(spare)


PLACEMENTS = ("sample", "decimate")
"""How :func:`build_graph` places the nodes (see the module docstring)."""


def build_graph(vertices: object, faces: object, num_nodes: int = 1000,
                max_influences: int = 4, placement: str = "sample") -> GraphData:
    """Build the deformation graph of a mesh (see the module docstring).

    Args:
        vertices: ``(V, 3)`` mesh positions, metres (tensor or array).
        faces: ``(F, 3)`` triangles (tensor or array). Several components and
            non-manifold edges are fine.
        num_nodes: About how many nodes, ``>= 1``.
        max_influences: ``K``, nodes per vertex, ``>= 1``.
        placement: ``"sample"`` or ``"decimate"`` (:data:`PLACEMENTS`).

    Returns:
        A :class:`GraphData`.

    Raises:
        ShapeError: On a malformed mesh or bad counts.
    """
    from scipy.sparse.csgraph import connected_components, dijkstra
    from scipy.spatial import cKDTree

    if isinstance(num_nodes, bool) or not isinstance(num_nodes, int) or num_nodes < 1:
        raise ShapeError(f"num_nodes must be a positive integer, got {num_nodes!r}")
    if isinstance(max_influences, bool) or not isinstance(max_influences, int) \
            or max_influences < 1:
        raise ShapeError(f"max_influences must be a positive integer, got {max_influences!r}")
    if placement not in PLACEMENTS:
        raise ShapeError(f"placement must be one of {', '.join(PLACEMENTS)}, got {placement!r}")
    v, f = _as_mesh(vertices, faces)
    n = v.shape[0]
    used = np.zeros(n, bool)
    used[f.reshape(-1)] = True
    graph = edge_graph(v, mesh_edges(f))
    _, comp = connected_components(graph, directed=False)
    if placement == "sample":
        nodes, und = _sampled_nodes(v, f, used, graph, num_nodes)
    else:
        nodes, und = _decimated_nodes(v, f, used, num_nodes)
    # A component the decimation left without a node gets one, near its centroid.
    has = np.zeros(comp.max() + 1, bool)
    has[comp[nodes]] = True
    extra = []
    for c in np.flatnonzero(~has):
        members = np.flatnonzero((comp == c) & used)
        if members.size == 0:
            continue
        centre = v[members].mean(0)
        extra.append(members[np.argmin(np.linalg.norm(v[members] - centre, axis=1))])
    if extra:
        nodes = np.concatenate([nodes, np.asarray(extra, dtype=np.int64)])
    m = nodes.size
    if und.size:  # graph edges whose ends lie on different components cannot carry ARAP
        und = und[comp[nodes[und[:, 0]]] == comp[nodes[und[:, 1]]]]
    k = min(max_influences, m)
    best_logw = np.full((n, k), -np.inf)
    best_idx = np.zeros((n, k), np.int64)
    radius = np.zeros(m)
    joined: list[list[int]] = [[] for _ in range(m)]
    for a, b in und:
        joined[a].append(int(b))
        joined[b].append(int(a))
    # Each node searches REACH times its longest edge; chunks of similar reach share a limit.
    length = np.linalg.norm(v[nodes[und[:, 0]]] - v[nodes[und[:, 1]]], axis=1) \
        if und.size else np.zeros(0)
    longest = np.zeros(m)
    if und.size:
        np.maximum.at(longest, und[:, 0], length)
        np.maximum.at(longest, und[:, 1], length)
    reach = np.where(longest > 0, REACH * longest, np.inf)
    order = np.argsort(reach, kind="stable")
    for start in range(0, m, _CHUNK):
        ids = order[start:start + _CHUNK]
        limit = float(reach[ids].max())
        d = np.asarray(dijkstra(graph, directed=False, indices=nodes[ids], limit=limit))
        for row, i in enumerate(ids):
            d[row, d[row] > reach[i]] = np.inf
            if joined[i]:
                dn = d[row, nodes[joined[i]]]
                if not np.isfinite(dn).all():  # beyond the reach: measure those exactly
                    exact = np.asarray(dijkstra(graph, directed=False, indices=[nodes[i]]))[0]
                    dn = exact[nodes[joined[i]]]
                finite = dn[np.isfinite(dn)]
                radius[i] = float(finite.max()) if finite.size else 0.0
            if radius[i] <= 0:  # isolated: reach its whole component
                exact = np.asarray(dijkstra(graph, directed=False, indices=[nodes[i]]))[0]
                finite = exact[np.isfinite(exact)]
                radius[i] = max(float(finite.max()) if finite.size else 0.0, 1e-6)
                d[row] = np.minimum(d[row], exact)
        logw = -np.square(d) / (2.0 * np.square(radius[ids, None]))  # (c, V); -inf beyond
        cand = np.concatenate([best_logw, logw.T], axis=1)
        idx = np.concatenate([best_idx, np.broadcast_to(ids, (n, ids.size))], axis=1)
        top = np.argpartition(-cand, k - 1, axis=1)[:, :k]
        best_logw = np.take_along_axis(cand, top, 1)
        best_idx = np.take_along_axis(idx, top, 1)
    # Vertices with no node within reach: the geodesically nearest node, weight 1.
    lost = ~np.isfinite(best_logw).any(1) & used
    if lost.any():
        _, _, src = dijkstra(graph, directed=False, indices=nodes, min_only=True,
                             return_predecessors=True)
        lookup = np.full(n, -1)
        lookup[nodes] = np.arange(m)
        best_idx[lost, 0] = lookup[src[lost]]
        best_logw[lost, 0] = 0.0
    # Vertices in no face: the nearest node in space.
    if (~used).any():
        near = cKDTree(v[nodes]).query(v[~used])[1]
        best_idx[~used, 0] = near
        best_logw[~used] = -np.inf
        best_logw[~used, 0] = 0.0
    order = np.argsort(-best_logw, axis=1, kind="stable")
    best_logw = np.take_along_axis(best_logw, order, 1)
    best_idx = np.take_along_axis(best_idx, order, 1)
    w = np.exp(best_logw - best_logw[:, :1])
    w /= w.sum(1, keepdims=True)
    _distinct_slots(best_idx, w > 0, m)
    edges = np.concatenate([und, und[:, ::-1]]) if und.size else np.zeros((0, 2), np.int64)
    return GraphData(node_vertex=nodes.astype(np.int64), nodes=v[nodes].copy(),
                     edges=np.ascontiguousarray(edges, dtype=np.int64), radius=radius,
                     neighbours=best_idx.astype(np.int64), weights=w)


__all__ = ["PLACEMENTS", "REACH", "GraphData", "build_graph", "edge_graph", "geodesic_distances",
           "mesh_edges"]
