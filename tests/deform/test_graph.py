"""Building the deformation graph: nodes, edges, geodesic radii and weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from torchcap.deform.graph import build_graph, geodesic_distances, mesh_edges
from torchcap.errors import ShapeError
from torchcap.rig import Template
from torchcap.rig.joints import JOINT_INDEX, PARAM_NAMES


def _check_weights(g, num_vertices: int, k: int) -> None:
    assert g.neighbours.shape == g.weights.shape == (num_vertices, k)
    assert (g.weights >= 0).all()
    np.testing.assert_allclose(g.weights.sum(1), 1.0, atol=1e-12)
    assert (g.weights[:, 0] > 0).all()  # every vertex has a node
    assert g.neighbours.min() >= 0 and g.neighbours.max() < g.node_vertex.size
    srt = np.sort(g.neighbours, axis=1)
    assert (srt[:, 1:] != srt[:, :-1]).all()  # no node twice in a row


def _hairpin(n: int = 60, gap: float = 0.01):
    """A strip folded back on itself: its two arms lie ``gap`` apart, 1 m apart on the surface."""
    s = np.linspace(0.0, 1.0, n)
    width = np.array([0.0, 0.05])
    pts, faces = [], []
    for arm, z in ((0, 0.0), (1, gap)):
        for x in (s if arm == 0 else s[::-1]):
            for y in width:
                pts.append((x, y, z))
    # Join the arms at x = 1 with a short bridge, so the strip is one surface.
    cols = 2 * n
    for i in range(cols - 1):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        faces += [(a, c, b), (b, c, d)]
    return np.asarray(pts), np.asarray(faces)


def test_geodesics_follow_the_surface_not_the_gap() -> None:
    v, f = _hairpin()
    far = geodesic_distances(v, f, np.array([0]))[0]
    # Vertex 0 is the start of the lower arm; its twin above it is the end of the strip.
    twin = int(np.argmin(np.linalg.norm(v - (v[0] + [0, 0, 0.01]), axis=1)))
    assert np.linalg.norm(v[twin] - v[0]) < 0.011
    assert far[twin] > 1.9
    g = build_graph(v, f, num_nodes=30)
    _check_weights(g, v.shape[0], 4)
    lower = v[:, 2] < 0.005
    node_lower = lower[g.node_vertex]
    infl = node_lower[g.neighbours] | (g.weights == 0)  # the nodes of lower-arm vertices
    far_end = v[:, 0] < 0.5  # away from the bridge
    assert infl[lower & far_end].all()
    assert (~node_lower[g.neighbours] | (g.weights == 0))[~lower & far_end].all()
    # Euclidean nearest nodes would cross the gap.
    near = cKDTree(g.nodes).query(v, k=4)[1]
    assert (~node_lower[near]).any(1)[lower & far_end].sum() > 10


def test_the_default_template_with_arms_down_keeps_arms_off_the_torso() -> None:
    t = Template.default()
    p = torch.zeros(1, len(PARAM_NAMES))
    for name, value in (("left_shoulder_raise", -1.5), ("right_shoulder_raise", -1.5),
                        ("left_hip_abduct", -0.05), ("right_hip_abduct", -0.05)):
        p[0, PARAM_NAMES.index(name)] = value
    v = t.pose(p)[0]
    dom = t.skin_weights.to_dense(len(JOINT_INDEX)).argmax(1).numpy()
    arm = np.isin(dom, [JOINT_INDEX[n] for n in ("left_elbow", "left_wrist", "right_elbow",
                                                   "right_wrist")])
    torso = np.isin(dom, [JOINT_INDEX[n] for n in ("pelvis", "spine", "left_hip", "right_hip")])
    left_leg = np.isin(dom, [JOINT_INDEX["left_knee"], JOINT_INDEX["left_ankle"]])
    right_leg = np.isin(dom, [JOINT_INDEX["right_knee"], JOINT_INDEX["right_ankle"]])
    assert cKDTree(v[torso].numpy()).query(v[arm].numpy())[0].min() < 0.01  # they touch
    g = build_graph(v, t.faces, num_nodes=1000)
    _check_weights(g, v.shape[0], 4)
    assert 950 <= g.node_vertex.size <= 1050
    used = g.weights > 0
    node_dom = dom[g.node_vertex]
    assert not (np.isin(node_dom[g.neighbours], np.flatnonzero(np.bincount(dom[torso],
               minlength=16))) & used)[arm].any()
    assert not (np.isin(node_dom[g.neighbours], [JOINT_INDEX["left_knee"],
               JOINT_INDEX["left_ankle"]]) & used)[right_leg].any()
    assert not (np.isin(node_dom[g.neighbours], [JOINT_INDEX["right_knee"],
               JOINT_INDEX["right_ankle"]]) & used)[left_leg].any()
    # Euclidean nearest nodes mix them.
    near = cKDTree(g.nodes).query(v.numpy(), k=4)[1]
    assert np.isin(node_dom[near], [JOINT_INDEX["pelvis"], JOINT_INDEX["spine"],
                                    JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]]
                   ).any(1)[arm].sum() > 50
    # Radius: the largest geodesic distance to the joined nodes, checked on a few nodes.
    und = g.edges
    for i in (0, 100, 500):
        joined = und[und[:, 0] == i, 1]
        d = geodesic_distances(v, t.faces, g.node_vertex[[i]])[0]
        assert g.radius[i] == pytest.approx(d[g.node_vertex[joined]].max(), rel=1e-9)


@pytest.mark.parametrize("placement", ["sample", "decimate"])
def test_graph_on_a_sphere(placement: str) -> None:
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    g = build_graph(s.vertices, s.faces, num_nodes=200, placement=placement)
    _check_weights(g, len(s.vertices), 4)
    assert 150 <= g.node_vertex.size <= 210
    # Edges go both ways, between distinct nodes, and each node is joined.
    pairs = {tuple(e) for e in g.edges.tolist()}
    assert all((b, a) in pairs for a, b in pairs)
    assert (g.edges[:, 0] != g.edges[:, 1]).all()
    assert np.isin(np.arange(g.node_vertex.size), g.edges[:, 0]).all()
    np.testing.assert_array_equal(g.nodes, s.vertices[g.node_vertex])
    # A sphere's geodesic radius exceeds the chord of its longest edge, and is near it.
    chord = np.linalg.norm(g.nodes[g.edges[:, 0]] - g.nodes[g.edges[:, 1]], axis=1)
    longest = np.zeros(g.node_vertex.size)
    np.maximum.at(longest, g.edges[:, 0], chord)
    assert (g.radius >= longest - 1e-12).all() and (g.radius < 1.3 * longest).all()


def test_geodesic_distance_on_a_plane_is_near_the_straight_line() -> None:
    plane = trimesh.creation.box(extents=(1.0, 1.0, 1e-3))
    grid = trimesh.remesh.subdivide_to_size(plane.vertices, plane.faces, max_edge=0.02)
    v, f = grid
    top = v[:, 2] > 0
    src = int(np.flatnonzero(top)[np.argmin(np.linalg.norm(v[top, :2], axis=1))])
    d = geodesic_distances(v, f, np.array([src]))[0]
    straight = np.linalg.norm(v - v[src], axis=1)
    assert (d[top] >= straight[top] - 1e-9).all()
    assert np.median(d[top] / np.maximum(straight[top], 1e-9)) < 1.15


def test_several_components_non_manifold_edges_and_stray_vertices() -> None:
    big = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    small = trimesh.creation.icosphere(subdivisions=1, radius=0.02)
    small.apply_translation((2.0, 0.0, 0.0))
    v = np.concatenate([big.vertices, small.vertices, [[0.0, 3.0, 0.0]]])
    f = np.concatenate([big.faces, small.faces + len(big.vertices)])
    # A fin: a third face on an edge of the big sphere (non-manifold).
    a, b = mesh_edges(big.faces)[0]
    v = np.concatenate([v, [[0.0, 0.0, 0.9]]])
    f = np.concatenate([f, [[a, b, len(v) - 1]]])
    g = build_graph(v, f, num_nodes=100)
    _check_weights(g, len(v), 4)
    small_ids = np.arange(len(big.vertices), len(big.vertices) + len(small.vertices))
    small_nodes = np.isin(g.node_vertex, small_ids)
    assert small_nodes.any()  # the small part has its own node
    # Its vertices use only its nodes, and no graph edge joins the parts.
    assert small_nodes[g.neighbours[small_ids]][g.weights[small_ids] > 0].all()
    assert (small_nodes[g.edges[:, 0]] == small_nodes[g.edges[:, 1]]).all()
    # The stray vertex (in no face) takes its nearest node in space.
    stray = len(big.vertices) + len(small.vertices)
    nearest = np.argmin(np.linalg.norm(g.nodes - v[stray], axis=1))
    assert g.neighbours[stray, 0] == nearest and g.weights[stray, 0] == 1.0


def test_fewer_vertices_than_nodes_uses_every_vertex() -> None:
    s = trimesh.creation.icosphere(subdivisions=1)
    g = build_graph(s.vertices, s.faces, num_nodes=1000)
    np.testing.assert_array_equal(np.sort(g.node_vertex), np.arange(len(s.vertices)))
    assert g.edges.shape[0] == 2 * len(mesh_edges(s.faces))
    _check_weights(g, len(s.vertices), 4)


@pytest.mark.parametrize("case", ["vertices", "nan", "faces", "range", "nodes", "influences",
                                  "placement"])
def test_bad_input_raises(case: str) -> None:
    s = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.array(s.vertices), np.array(s.faces)
    kwargs: dict = {}
    if case == "vertices":
        v = v[:, :2]
    elif case == "nan":
        v[3, 1] = np.nan
    elif case == "faces":
        f = f.astype(np.float64)
    elif case == "range":
        f[0, 0] = len(v)
    elif case == "nodes":
        kwargs["num_nodes"] = 0
    elif case == "influences":
        kwargs["max_influences"] = 0
    else:
        kwargs["placement"] = "random"
    with pytest.raises(ShapeError):
        build_graph(v, f, **kwargs)
