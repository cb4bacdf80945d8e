"""Cameras of an orbit by structure from motion (pycolmap, CPU).

:func:`reconstruct` writes the chosen frames as JPEG files into a working
folder and runs COLMAP's pipeline through pycolmap:

1. SIFT features (one shared camera for the whole video, ``SIMPLE_RADIAL``;
   images downscaled to :data:`MAX_IMAGE_SIZE` for the features);
2. matching of each frame with its :data:`OVERLAP` neighbours in time on both
   sides, *around the circle* (the last frames also match the first ones: the
   orbit closes), geometrically verified;
3. incremental mapping; the largest reconstruction is kept.

The same frames give the same cameras: COLMAP's random generator is seeded
(:data:`SEED`) and, by default, every step runs on one thread. With several, the
RANSAC samples of the matching's verification come from per-thread generators
and the work reaches the threads in a different order from run to run: a 24-frame
test orbit's reprojection error varied 0.350-0.361 px between identical runs, two
runs in one process came out in different world frames, and one CI run failed its
build. ``threads`` above 1 is faster and gives up that.

The result (:class:`SfmResult`) holds, per registered frame, the camera in
OpenCV's convention (``p_cam = R p_world + t``; pycolmap's ``cam_from_world``)
and the shared intrinsics, the sparse points and the mean reprojection error.
The world is COLMAP's: arbitrary scale and axes (:mod:`torchcap.scan.align` fixes
both). pycolmap is an optional dependency (``pip install 'torchcap[template]'``).
"""

from __future__ import annotations

import importlib.util
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from torchcap.errors import ConfigError, InputFileError

MAX_IMAGE_SIZE = 1600
"""Longest image side for feature extraction, pixels."""

MAX_FEATURES = 6000
"""SIFT features per image."""

OVERLAP = 6
"""Neighbours in time (each side, around the circle) each frame is matched with."""

SEED = 0
"""Seed of COLMAP's random generator (:func:`reconstruct`)."""

MIN_REGISTERED = 0.5
"""The share of the frames that must register."""

HINT = "install pycolmap (pip install 'torchcap[template]')"


def have_pycolmap() -> bool:
    """Whether pycolmap can be imported."""
    return importlib.util.find_spec("pycolmap") is not None


@dataclass
class SfmResult:
    """Cameras and points of an orbit.

    Attributes:
        frames: The frame numbers that registered, increasing (``M`` of them).
        K: Shared intrinsics ``(3, 3)`` at the frames' full resolution.
        distortion: The ``SIMPLE_RADIAL`` coefficient ``k`` (the hull ignores it).
        R: World-to-camera rotations ``(M, 3, 3)``.
        t: World-to-camera translations ``(M, 3)``.
        points: Sparse scene points ``(P, 3)``.
        reprojection_px: Mean reprojection error of the points, pixels.
        attempted: Frames given to the reconstruction.
        timings: Seconds: ``features``, ``matching``, ``mapping``.
    """

    frames: list[int]
    K: np.ndarray
    distortion: float
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    reprojection_px: float
    attempted: int
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def registered_share(self) -> float:
        """Registered frames over attempted ones."""
        return len(self.frames) / max(self.attempted, 1)

    @property
    def centres(self) -> np.ndarray:
        """Camera centres ``-R^T t`` in the world, ``(M, 3)``."""
        return -np.einsum("mji,mj->mi", self.R, self.t)


def circular_pairs(names: list[str], overlap: int = OVERLAP) -> list[tuple[str, str]]:
    """Each name with its ``overlap`` successors around the circle (each pair once).

    Example:
        >>> circular_pairs(["a", "b", "c", "d"], 1)
        [('a', 'b'), ('a', 'd'), ('b', 'c'), ('c', 'd')]
    """
    n = len(names)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for d in range(1, min(overlap, n - 1) + 1):
            j = (i + d) % n
            pairs.add((min(i, j), max(i, j)))
    return [(names[a], names[b]) for a, b in sorted(pairs)]


def _write_images(frames: dict[int, np.ndarray], folder: Path) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i in sorted(frames):
        name = f"frame_{i:06d}.jpg"
        bgr = np.ascontiguousarray(frames[i])
        if not cv2.imwrite(str(folder / name), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise InputFileError(f"could not write {folder / name}; check the --out folder")
        names.append(name)
    return names


def reconstruct(frames: dict[int, np.ndarray], work: str | os.PathLike[str], *,
                overlap: int = OVERLAP, max_image_size: int = MAX_IMAGE_SIZE,
                max_features: int = MAX_FEATURES, threads: int = 1) -> SfmResult:
    """Structure from motion of the chosen frames (module doc).

    Args:
        frames: Frame number to BGR uint8 image ``(H, W, 3)`` (as the frame sources
            give them), all the same size.
        work: Working folder (images, database, models; created).
        overlap: Neighbours matched on each side.
        max_image_size: Longest side for the features.
        max_features: SIFT features per image.
        threads: CPU threads of every step (``-1``: all); 1 gives the same cameras
            for the same frames (module doc).

    Returns:
        The :class:`SfmResult` of the largest reconstruction.

    Raises:
        ConfigError: If pycolmap is not installed.
        InputFileError: If nothing registers, or fewer than :data:`MIN_REGISTERED`
            of the frames (with what kind of video is needed).
    """
    if not have_pycolmap():
        raise ConfigError(f"torchcap template build needs pycolmap; {HINT}")
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's progress lines would flood the terminal
    pycolmap.logging.stderrthreshold = 2
    pycolmap.set_random_seed(SEED)
    root = Path(work)
    images = root / "images"
    names = _write_images(frames, images)
    db = root / "database.db"
    if db.exists():
        db.unlink()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = int(max_image_size)
    extraction.num_threads = int(threads)
    extraction.sift.max_num_features = int(max_features)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    pycolmap.extract_features(db, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    timings["features"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pairs_file = root / "pairs.txt"
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in circular_pairs(names, overlap)))
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_file)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = int(threads)
    pycolmap.match_image_pairs(db, matching_options=matching, pairing_options=pairing,
                               device=pycolmap.Device.cpu)
    timings["matching"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    models = root / "sparse"
    models.mkdir(exist_ok=True)
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = int(threads)
    maps = pycolmap.incremental_mapping(db, images, models, options=options)
    timings["mapping"] = time.perf_counter() - t0
    if not maps:
        raise InputFileError(
            "structure from motion registered no frame: the camera must walk a full circle "
            "around the still actor (a moving camera, a textured scene, no zoom)")
    rec = max(maps.values(), key=lambda r: r.num_reg_images())
    return _result(rec, names, len(frames), timings)


def _result(rec: object, names: list[str], attempted: int, timings: dict[str, float]
            ) -> SfmResult:
    frames, rots, trans = [], [], []
    by_name = {img.name: img for img in rec.images.values()}  # type: ignore[attr-defined]
    cam = None
    for name in names:
        img = by_name.get(name)
        if img is None or not img.has_pose:
            continue
        pose = img.cam_from_world() if callable(img.cam_from_world) else img.cam_from_world
        m = np.asarray(pose.matrix(), dtype=np.float64)  # (3, 4)
        frames.append(int(name[6:12]))
        rots.append(m[:, :3])
        trans.append(m[:, 3])
        cam = rec.cameras[img.camera_id]  # type: ignore[attr-defined]
    share = len(frames) / max(attempted, 1)
    if cam is None or share < MIN_REGISTERED:
        raise InputFileError(
            f"structure from motion registered {len(frames)} of {attempted} frames (fewer than "
            f"{MIN_REGISTERED:.0%}): film a full, slow circle around the still actor in a "
            "textured place, with the whole body in view")
    params = np.asarray(cam.params, dtype=np.float64)  # SIMPLE_RADIAL: f, cx, cy, k
    k = np.array([[params[0], 0.0, params[1]], [0.0, params[0], params[2]], [0.0, 0.0, 1.0]])
    points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)  # type: ignore[attr-defined]
    err = float(rec.compute_mean_reprojection_error())  # type: ignore[attr-defined]
    return SfmResult(frames, k, float(params[3]) if len(params) > 3 else 0.0, np.stack(rots),
                     np.stack(trans), points, err, attempted, timings)


__all__ = ["HINT", "MAX_FEATURES", "MAX_IMAGE_SIZE", "MIN_REGISTERED", "OVERLAP", "SfmResult",
           "circular_pairs", "have_pycolmap", "reconstruct"]
