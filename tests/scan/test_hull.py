"""The visual hull: carving a sphere from analytic silhouettes, coarse to fine, tolerance, flags."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcap.errors import ShapeError
from torchcap.scan import Hull, carve, consensus_tolerance_for, flag_inconsistent

W, H = 96, 72
F = 80.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
BOUNDS = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])


def look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R, t`` of an OpenCV camera at ``eye`` looking at ``target`` (y down)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    return rot, -rot @ eye


def orbit(n: int, dist: float, elev_deg: float = 25.0, centre: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` cameras on a circle about the y axis, elevations alternating +-``elev_deg``."""
    c = np.zeros(3) if centre is None else centre
    rs, ts = [], []
    for i in range(n):
        a = 2 * np.pi * i / n
        e = np.radians(elev_deg) * (-1) ** i
        eye = c + dist * np.array([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)])
        r, t = look_at(eye, c)
        rs.append(r)
        ts.append(t)
    return np.array(rs), np.array(ts)


def sphere_masks(k: np.ndarray, rs: np.ndarray, ts: np.ndarray,
                 spheres: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Exact silhouettes (per pixel centre) of a union of spheres: ``(N, H, W)`` bool."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    ks = np.broadcast_to(k, (len(rs), 3, 3))
    out = np.zeros((len(rs), H, W), dtype=bool)
    for i, (r, t) in enumerate(zip(rs, ts, strict=True)):
        d = np.stack([u, v, np.ones_like(u)], -1).astype(float) @ np.linalg.inv(ks[i]).T
        for centre, radius in spheres:
            c = r @ centre + t
            cd = d @ c
            dist2 = c @ c - cd**2 / (d * d).sum(-1)
            out[i] |= (dist2 <= radius**2) & (cd > 0)
    return out


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rs, ts = orbit(20, 4.0)
    return sphere_masks(K, rs, ts, [(np.zeros(3), 1.0)]), rs, ts


@pytest.fixture(scope="module")
def sphere_hull(scene) -> Hull:
    masks, rs, ts = scene
    return carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=8)


def surface_radii(hull: Hull) -> np.ndarray:
    """Radii of the occupied voxels with an empty 6-neighbour."""
    occ = np.pad(hull.occupancy, 1)
    inner = occ[1:-1, 1:-1, 1:-1]
    boundary = inner & ~(occ[:-2, 1:-1, 1:-1] & occ[2:, 1:-1, 1:-1] & occ[1:-1, :-2, 1:-1]
                         & occ[1:-1, 2:, 1:-1] & occ[1:-1, 1:-1, :-2] & occ[1:-1, 1:-1, 2:])
    return np.linalg.norm(hull.centres(np.argwhere(boundary)), axis=1)


def radii(hull: Hull, occupied: bool) -> np.ndarray:
    return np.linalg.norm(hull.centres(np.argwhere(hull.occupancy == occupied)), axis=1)


def test_grid_geometry(sphere_hull: Hull) -> None:
    assert sphere_hull.shape == (64, 64, 64)
    assert sphere_hull.occupancy.dtype == np.bool_
    assert sphere_hull.voxel_size == pytest.approx(3.0 / 64)
    np.testing.assert_allclose(sphere_hull.origin, BOUNDS[0] + sphere_hull.voxel_size / 2)
    assert sphere_hull.views_seen.shape == sphere_hull.disagreement.shape == (20,)
    np.testing.assert_allclose(sphere_hull.views_seen, 1.0)  # the whole sphere in every image


def test_non_cubic_box_has_cubic_voxels(scene) -> None:
    masks, rs, ts = scene
    bounds = np.array([[-1.5, -1.2, -1.0], [1.5, 1.2, 1.0]])
    hull = carve(masks, K, rs, ts, bounds, resolution=60, coarse=15)  # two levels
    assert hull.voxel_size == pytest.approx(0.05)
    assert hull.shape == (60, 48, 40)
    np.testing.assert_allclose(hull.centres(np.array(hull.shape) - 1) + hull.origin,
                               bounds[0] + bounds[1] + 0.0, atol=1e-9)  # centred on the box


def test_sphere_hull_is_a_tight_superset(sphere_hull: Hull) -> None:
    s = sphere_hull.voxel_size
    half_pixel = 0.5 * 3.0 / F  # at the sphere's nearest depth
    r_surf = surface_radii(sphere_hull)
    assert abs(float(np.mean(r_surf)) - 1.0) < 1.0 * s
    assert float(np.mean(np.abs(r_surf - 1.0))) < 1.5 * s
    assert float(r_surf.max()) < 1.0 + 3 * s
    # a superset: every voxel well inside the sphere is inside the hull
    assert float(radii(sphere_hull, occupied=False).min()) > 1.0 - s - half_pixel
    volume = sphere_hull.occupancy.sum() * s**3
    assert 4 / 3 * np.pi * 0.97 < volume < 4 / 3 * np.pi * 1.1


def test_coarse_to_fine_matches_dense() -> None:
    rs, ts = orbit(16, 4.0)
    spheres = [(np.zeros(3), 0.8), (np.array([0.6, -0.5, 0.3]), 0.45)]
    masks = sphere_masks(K, rs, ts, spheres)
    dense = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=64)
    fine = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=8)
    assert dense.shape == fine.shape
    np.testing.assert_allclose(dense.origin, fine.origin)
    differ = int((dense.occupancy != fine.occupancy).sum())
    assert differ <= 1e-3 * dense.occupancy.sum()
    np.testing.assert_allclose(dense.disagreement, fine.disagreement, atol=2e-3)


def test_a_limb_thinner_than_a_coarse_cell_survives() -> None:
    """A ball with a thin rod (an arm, 1/4 of a coarse cell thick) reaching out of it."""
    rs, ts = orbit(16, 4.0)
    rod = [(np.array([x, 0.05, 0.02]), 0.045) for x in np.linspace(0.5, 1.35, 40)]
    masks = sphere_masks(K, rs, ts, [(np.zeros(3), 0.5), *rod])
    dense = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=64)
    kept = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=8, keep_thin=True)
    lost = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=8)

    def reach(hull: Hull) -> float:  # how far out along x the occupied voxels go
        c = hull.centres(np.argwhere(hull.occupancy))
        near_axis = (np.abs(c[:, 1] - 0.05) < 0.15) & (np.abs(c[:, 2] - 0.02) < 0.15)
        return float(c[near_axis, 0].max())

    assert reach(dense) > 1.3  # the rod is there on the dense grid
    assert reach(lost) < 1.0  # the band alone loses most of it (cells of 0.375 wide)
    assert reach(kept) > 1.3
    differ = int((dense.occupancy != kept.occupancy).sum())
    assert differ <= 2e-3 * dense.occupancy.sum()


def test_chunking_does_not_change_the_result(scene, sphere_hull: Hull) -> None:
    masks, rs, ts = scene
    small = carve(masks, K, rs, ts, BOUNDS, resolution=64, coarse=8, chunk=777)
    np.testing.assert_array_equal(small.occupancy, sphere_hull.occupancy)
    np.testing.assert_allclose(small.disagreement, sphere_hull.disagreement)


def test_torch_inputs_and_one_k_per_view(scene, sphere_hull: Hull) -> None:
    masks, rs, ts = scene
    hull = carve(torch.from_numpy(masks), torch.from_numpy(np.tile(K, (20, 1, 1))),
                 torch.from_numpy(rs).float(), torch.from_numpy(ts), torch.from_numpy(BOUNDS),
                 resolution=32)
    assert hull.shape == (32, 32, 32)
    hull = carve(torch.from_numpy(masks).to(torch.uint8), torch.from_numpy(np.tile(K, (20, 1, 1))),
                 torch.from_numpy(rs), torch.from_numpy(ts), BOUNDS, resolution=64, coarse=8)
    np.testing.assert_array_equal(hull.occupancy, sphere_hull.occupancy)


def test_far_from_the_world_origin() -> None:
    # SfM worlds can sit far from 0: the carving must not lose float32 precision there
    shift = np.array([3e4, -2e4, 5e4])
    rs, ts = orbit(12, 4.0, centre=shift)
    masks = sphere_masks(K, rs, ts, [(shift, 1.0)])
    hull = carve(masks, K, rs, ts, BOUNDS + shift, resolution=32, coarse=8)
    rs0, ts0 = orbit(12, 4.0)
    ref = carve(sphere_masks(K, rs0, ts0, [(np.zeros(3), 1.0)]), K, rs0, ts0, BOUNDS,
                resolution=32, coarse=8)
    assert int((hull.occupancy != ref.occupancy).sum()) <= 2


def test_tolerance_survives_a_corrupted_view(scene, sphere_hull: Hull) -> None:
    masks, rs, ts = scene
    bad = masks.copy()
    bad[3, :, : W // 2] = False  # half of view 3's silhouette erased
    strict = carve(bad, K, rs, ts, BOUNDS, resolution=64, coarse=8)
    tolerant = carve(bad, K, rs, ts, BOUNDS, resolution=64, coarse=8, tolerance=1)
    clean = sphere_hull.occupancy
    assert strict.occupancy.sum() < 0.7 * clean.sum()  # tolerance 0 loses part of the shape
    kept = (tolerant.occupancy & clean).sum() / clean.sum()
    assert kept > 0.999
    assert tolerant.occupancy.sum() < 1.05 * clean.sum()
    for hull in (strict, tolerant):
        assert flag_inconsistent(hull).tolist() == [3]
        assert hull.disagreement[3] > 0.3
    assert flag_inconsistent(sphere_hull).tolist() == []
    assert float(np.max(sphere_hull.disagreement)) < 0.02


def test_flag_threshold_and_k() -> None:
    hull = Hull(np.ones((1, 1, 1), bool), np.zeros(3), 1.0, np.array([1, 1, 1, 1, 0.0]),
                np.array([0.01, 0.011, 0.012, 0.04, 0.9]), 0, 1)
    assert flag_inconsistent(hull).tolist() == [3]  # view 4 sees none of the hull: not judged
    assert flag_inconsistent(hull, threshold=0.05).tolist() == []
    assert flag_inconsistent(hull, threshold=0.0, k=0.0).tolist() == [2, 3]
    with pytest.raises(ShapeError, match="threshold"):
        flag_inconsistent(hull, threshold=2.0)
    with pytest.raises(ShapeError, match="k must"):
        flag_inconsistent(hull, k=-1.0)


def test_views_partly_outside_the_image_do_not_carve(scene) -> None:
    masks, rs, ts = scene
    ks = np.tile(K, (20, 1, 1))
    # view 0 zoomed in so far that the sphere covers its whole image: it carves nothing
    zoom = ks.copy()
    zoom[0, 0, 0] = zoom[0, 1, 1] = 400.0
    zmasks = masks.copy()
    zmasks[0] = sphere_masks(zoom[0], rs[:1], ts[:1], [(np.zeros(3), 1.0)])[0]
    assert zmasks[0].all()
    zoomed = carve(zmasks, zoom, rs, ts, BOUNDS, resolution=64, coarse=8)
    others = carve(masks[1:], K, rs[1:], ts[1:], BOUNDS, resolution=64, coarse=8)
    np.testing.assert_array_equal(zoomed.occupancy, others.occupancy)
    assert zoomed.views_seen[0] < 0.5 and zoomed.disagreement[0] == 0.0
    # view 0 with its principal point moved so that the sphere's left half leaves the image
    shifted = ks.copy()
    shifted[0, 0, 2] = -5.0
    smasks = masks.copy()
    smasks[0] = sphere_masks(shifted[0], rs[:1], ts[:1], [(np.zeros(3), 1.0)])[0]
    assert smasks[0][:, 0].any()  # the silhouette is cut by the image border
    hull = carve(smasks, shifted, rs, ts, BOUNDS, resolution=64, coarse=8)
    s = hull.voxel_size
    assert float(radii(hull, occupied=False).min()) > 1.0 - s - 0.5 * 3.0 / F
    assert not (hull.occupancy & ~others.occupancy).any()
    assert 0.3 < hull.views_seen[0] < 0.8
    assert flag_inconsistent(hull).tolist() == []


def test_consensus_tolerance_default() -> None:
    assert [consensus_tolerance_for(n) for n in (1, 2, 3, 16, 24, 100)] == [0, 0, 1, 2, 3, 3]
    assert consensus_tolerance_for(20, tolerance=5) == 5


def test_bad_inputs(scene) -> None:
    masks, rs, ts = scene
    with pytest.raises(ShapeError, match=r"R must have shape \(N, 3, 3\) with N = 20"):
        carve(masks, K, rs[:19], ts, BOUNDS)
    with pytest.raises(ShapeError, match=r"t must have shape"):
        carve(masks, K, rs, ts[:, :2], BOUNDS)
    with pytest.raises(ShapeError, match=r"K must have shape"):
        carve(masks, np.tile(K, (3, 1, 1)), rs, ts, BOUNDS)
    with pytest.raises(ShapeError, match=r"masks must have shape \(N, H, W\)"):
        carve(masks[0], K, rs, ts, BOUNDS)
    with pytest.raises(ShapeError, match="masks must be bool"):
        carve(masks.astype(np.float32), K, rs, ts, BOUNDS)
    nan_r = rs.copy()
    nan_r[4, 1, 1] = np.nan
    with pytest.raises(ShapeError, match=r"R contains non-finite values \(first at index \(4, 1"):
        carve(masks, K, nan_r, ts, BOUNDS)
    inf_t = ts.copy()
    inf_t[2, 0] = np.inf
    with pytest.raises(ShapeError, match="t contains non-finite"):
        carve(masks, K, rs, inf_t, BOUNDS)
    with pytest.raises(ShapeError, match="K contains non-finite"):
        carve(masks, K * np.nan, rs, ts, BOUNDS)
    with pytest.raises(ShapeError, match="not a rotation"):
        carve(masks, K, rs * 2.0, ts, BOUNDS)
    with pytest.raises(ShapeError, match="focal length"):
        carve(masks, K * np.array([[-1.0], [1.0], [1.0]]), rs, ts, BOUNDS)
    with pytest.raises(ShapeError, match="max > min"):
        carve(masks, K, rs, ts, BOUNDS[::-1])
    with pytest.raises(ShapeError, match="max > min"):
        carve(masks, K, rs, ts, np.array([[0.0, 0, 0], [1, 0, 1]]))
    with pytest.raises(ShapeError, match=r"bounds must have shape \(2, 3\)"):
        carve(masks, K, rs, ts, BOUNDS.ravel())
    with pytest.raises(ShapeError, match="tolerance"):
        carve(masks, K, rs, ts, BOUNDS, tolerance=20)
    with pytest.raises(ShapeError, match="resolution"):
        carve(masks, K, rs, ts, BOUNDS, resolution=1)
    with pytest.raises(ShapeError, match="chunk"):
        carve(masks, K, rs, ts, BOUNDS, chunk=0)
    with pytest.raises(ShapeError, match="numpy array or torch.Tensor"):
        carve(masks.tolist(), K, rs, ts, BOUNDS)  # type: ignore[arg-type]
