"""``torchcap template build``: a rigged template of the actor from a video orbiting them.

:func:`build_template` runs, on a video (or image folder) in which the actor
stands still in a T-pose or an A-pose while the camera circles them:

1. **frames** -- about 60 sharp frames spread evenly over the clip
   (:mod:`torchcap.scan.frames`);
2. **detect** -- the joint detector (the subject chosen as ``fit`` does) with its
   person probability, on those frames;
3. **cameras** -- structure from motion (:mod:`torchcap.scan.sfm`, pycolmap);
4. **silhouettes** -- torchcap's GrabCut per registered frame, its trimap from the
   person probability and the detected skeleton (:func:`frame_silhouette`);
5. **joints** -- the 16 joints triangulated from the registered views
   (:mod:`torchcap.scan.triangulate`);
6. **shape** -- the visual hull of the silhouettes (:mod:`torchcap.scan.hull`),
   meshed, made watertight and decimated (:mod:`torchcap.scan.mesh`), the depth of
   near-horizontal arms, which the orbit cannot carve, limited
   (:mod:`torchcap.scan.limb_depth`), coloured from the views
   (:mod:`torchcap.scan.colour`);
7. **scale and axes** -- from ``--height`` or the bone lengths
   (:mod:`torchcap.scan.align`);
8. **rig** -- the joints moved from the detector's landmarks to the joints' centres
   (:func:`anatomical_joints`), the bind pose checked against the joint limits, heat
   skin weights
   (:func:`torchcap.rig.heat_weights.compute_skin_weights`).

It writes ``template.glb`` (:func:`torchcap.io.gltf.save_gltf_template`: loads
with ``Template.load``), ``build.json`` (cameras, scale, timings, quality
figures) and ``contact_sheet.png`` into the output folder, and keeps its
working files (images, the SfM database and model) in ``work/`` there.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from torchcap.atomic import atomic_path, atomic_write_bytes
from torchcap.config import Config
from torchcap.errors import InputFileError
from torchcap.io.axes import to_body
from torchcap.media.sources import FrameSource
from torchcap.rig.joints import JOINT_INDEX, JOINT_NAMES, PARENTS
from torchcap.scan.align import HEIGHT_SPREAD, ActorFrame, actor_frame, check_height
from torchcap.scan.frames import MIN_FRAMES, pick_frames
from torchcap.scan.hull import Hull
from torchcap.scan.sfm import SfmResult, reconstruct

TEMPLATE_NAME = "template.glb"
BUILD_JSON_NAME = "build.json"
SHEET_NAME = "contact_sheet.png"
WORK_DIR = "work"
SILHOUETTES_NAME = "silhouettes.npz"
"""The registered views' silhouettes and their disagreement with the hull, in ``work/``."""

BONE_WIDTH_RATIO = 0.02
"""Width of the skeleton strokes of the trimap, over the person's height in pixels."""


@dataclass(frozen=True)
class BuildOptions:
    """Options of :func:`build_template` (the ``torchcap template build`` flags).

    Attributes:
        frames: Frames to reconstruct (``--frames``).
        height: The actor's height in metres (``--height``), or ``None``.
        resolution: Voxels along the longest side of the hull's box.
        target_vertices: Vertices of the template (default: the default template's).
        threshold_px: Reprojection error of a joint inlier, pixels.
        tolerance: Views a hull voxel may fall outside of and stay.
        name: The template's name.
        limb_aspect: Largest depth over height of a near-horizontal arm's cross-section,
            which the orbit's silhouettes cannot carve
            (:func:`torchcap.scan.limb_depth.limit_limb_depth`); ``None``: the hull's.
        hand_tolerance: Views a hull voxel about the hands (:func:`hand_region`) may fall
            outside of and stay (:func:`with_hands`); at most ``tolerance``: no exception.
    """

    frames: int = 60
    height: float | None = None
    resolution: int = 192
    target_vertices: int | None = None
    threshold_px: float = 12.0
    tolerance: int = 1
    name: str = "actor"
    limb_aspect: float | None = 1.2
    hand_tolerance: int = 3


@dataclass
class BuildResult:
    """What :func:`build_template` wrote and measured.

    Attributes:
        out_dir: The output folder.
        files: Files written.
        template: The rigged template.
        sfm: The cameras.
        frame: The SfM world to actor frame.
        figures: Quality figures (``build.json``'s ``quality``).
        timings: Seconds per step.
        warnings: One-line warnings (e.g. views where the actor moved).
    """

    out_dir: Path
    files: list[Path]
    template: Any
    sfm: SfmResult
    frame: ActorFrame
    figures: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


class ArrayFrames(FrameSource):
    """Frames held in memory as a :class:`~torchcap.media.sources.FrameSource` (BGR)."""

    def __init__(self, frames: list[np.ndarray], fps: float, name: str = "frames") -> None:
        if not frames:
            raise InputFileError("no frames to read")
        self.frames = frames
        self.name = name
        self.height, self.width = frames[0].shape[:2]
        self.fps = float(fps)
        self.count = len(frames)

    def __iter__(self) -> Iterator[np.ndarray]:
        """The frames in order."""
        return iter(self.frames)


def skeleton_mask(joints2d: np.ndarray, confidence: np.ndarray, shape: tuple[int, int],
                  width_px: int, min_confidence: float = 0.5) -> np.ndarray:
    """The detected skeleton drawn as strokes ``width_px`` wide: bool ``(H, W)``."""
    out = np.zeros(shape, dtype=np.uint8)
    for c, p in enumerate(PARENTS):
        if p < 0 or confidence[c] < min_confidence or confidence[p] < min_confidence:
            continue
        a = tuple(int(round(v)) for v in joints2d[p])
        b = tuple(int(round(v)) for v in joints2d[c])
        cv2.line(out, a, b, 1, thickness=max(1, int(width_px)))
    return out.astype(bool)


def frame_silhouette(image_bgr: np.ndarray, prob: np.ndarray, joints2d: np.ndarray,
                     confidence: np.ndarray, config: Config) -> np.ndarray:
    """The person's silhouette in one view: torchcap's GrabCut on a trimap from the cues.

    The model mask ``M`` is the person probability above 0.5 and the skeleton
    mask ``R`` the detected bones (:func:`skeleton_mask`); the trimap and the
    cut are the silhouette stage's (:mod:`torchcap.silhouette`).
    """
    from torchcap.silhouette.segment import segment_frame
    from torchcap.silhouette.trimap import make_trimap, radii_for

    m = prob > 0.5
    if not m.any():
        return m
    rows = np.flatnonzero(m.any(axis=1))
    height_px = int(rows[-1] - rows[0] + 1)
    r = skeleton_mask(joints2d, confidence, m.shape, max(2, int(BONE_WIDTH_RATIO * height_px)))
    _, erode, dilate = radii_for(m, config.silhouette)
    trimap = make_trimap(m, r, erode, dilate)
    return segment_frame(image_bgr, trimap, prob=prob, config=config.silhouette)


HULL_LEVELS = 2
"""Coarse-to-fine levels of the hull (:func:`torchcap.scan.hull.carve`): coarse cells of
``2^2`` voxels, about 3.5 cm at the default resolution. A part thinner than a coarse cell
can fall between the cells' centres and be carved away with its neighbours: with three
levels (7 cm cells) the MakeHuman orbit's hull lost its hands (arm span 1248 mm of 1581;
1301 with two, Chamfer 7.1 to 6.7 mm; the default orbit's hull the same either way)."""

HAND_REACH = 0.8
"""The hands' region (:func:`hand_region`) reaches this many forearm lengths past the wrist."""

HAND_RADIUS = 0.4
"""... and this many forearm lengths from the forearm's axis, extended."""


def hand_region(points: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Which points lie about the hands: past each wrist, along its forearm.

    Args:
        points: ``(P, 3)``.
        joints: ``(16, 3)`` the triangulated joints, same frame.

    Returns:
        ``(P,)`` bool: within :data:`HAND_RADIUS` forearm lengths of the forearm's axis,
        from a tenth of a forearm before the wrist to :data:`HAND_REACH` past it.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    j = np.asarray(joints, dtype=np.float64)
    out = np.zeros(len(p), dtype=bool)
    for side in ("left", "right"):
        wrist, elbow = j[JOINT_INDEX[f"{side}_wrist"]], j[JOINT_INDEX[f"{side}_elbow"]]
        length = float(np.linalg.norm(wrist - elbow))
        if not np.isfinite(length) or length <= 0:
            continue
        axis = (wrist - elbow) / length
        along = (p - wrist) @ axis
        across = np.linalg.norm((p - wrist) - np.outer(along, axis), axis=1)
        out |= ((along > -0.1 * length) & (along < HAND_REACH * length)
                & (across < HAND_RADIUS * length))
    return out


def with_hands(hull: Hull, loose: Hull, joints: np.ndarray) -> Hull:
    """``hull`` plus the voxels about the hands that ``loose`` holds.

    ``loose`` is the same grid carved with more tolerance; the voxels it adds count
    only in :func:`hand_region`. A hand is the thinnest part of the body and the one
    GrabCut most often misses in a view (against a dark background, say); with the
    body's tolerance one or two such views cut it off at the wrist.
    """
    from dataclasses import replace

    extra = np.argwhere(np.asarray(loose.occupancy) & ~np.asarray(hull.occupancy))
    occupancy = np.array(hull.occupancy, copy=True)
    if len(extra):
        near = extra[hand_region(hull.centres(extra), joints)]
        occupancy[tuple(near.T)] = True
    return replace(hull, occupancy=occupancy)


BOX_MARGIN = 0.15
"""The hull's box: the joints' box grown by this share of its longest side on every side
(hands beyond the wrists, the head's top, the toes). Tight, so that every view sees it
whole: a corner no view sees is never carved."""

MAX_POSE_ERROR_M = 0.04
"""Largest joint error of the best bind pose within the joint limits: a still T-pose or
A-pose fits far closer (triangulation noise of a few mm); more means another pose."""


def rig_joints(joints: np.ndarray) -> np.ndarray:
    """The triangulated joints ``(16, 3)`` (body frame) as the rig's skeleton reaches them.

    The bind pose is fitted within the joint limits (:func:`torchcap.rig.bind_pose.
    fit_bind_params`) and its joints are returned: triangulation noise the skeleton's
    hinges cannot follow is dropped.

    Raises:
        RigError: If the best pose within the limits misses a joint by more than
            :data:`MAX_POSE_ERROR_M` (the actor did not stand in a T-pose or an A-pose).
    """
    from torchcap.errors import RigError
    from torchcap.rig.bind_pose import canonical_rest_joints, fit_bind_params
    from torchcap.rig.skeleton import Skeleton

    j = np.asarray(joints, dtype=np.float64)
    skeleton = Skeleton(torch.as_tensor(canonical_rest_joints(j), dtype=torch.float64))
    bind, err = fit_bind_params(skeleton, j - j[0])
    if err > MAX_POSE_ERROR_M:
        raise RigError(f"the actor's pose is outside the skeleton's joint limits (the best pose "
                       f"within them misses a joint by {1000 * err:.0f} mm); stand still in a "
                       "T-pose or an A-pose for the orbit")
    with torch.no_grad():
        fk = skeleton(torch.as_tensor(bind, dtype=torch.float64)[None]).joints[0].numpy()
    return fk + j[0]


TORSO_JOINTS = ("pelvis", "spine", "neck")
"""Joints the detector does not see as such (``model_joints``: BlazePose's pelvis is the middle
of its hips, its neck the middle of its shoulders): placed as the default template places them."""


def _torso_frame(j: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    from torchcap.rig.joints import JOINT_INDEX as ix

    hips = 0.5 * (j[ix["left_hip"]] + j[ix["right_hip"]])
    shoulders = 0.5 * (j[ix["left_shoulder"]] + j[ix["right_shoulder"]])
    up = shoulders - hips
    length = float(np.linalg.norm(up))
    y = up / max(length, 1e-12)
    x = (j[ix["left_hip"]] - j[ix["right_hip"]]) + (j[ix["left_shoulder"]]
                                                    - j[ix["right_shoulder"]])
    x = x - np.dot(x, y) * y
    x /= max(float(np.linalg.norm(x)), 1e-12)
    return hips, np.stack([x, y, np.cross(x, y)]), length


def model_skeleton(detected: np.ndarray, model_joints: np.ndarray | None) -> np.ndarray:
    """The template's own joints ``(16, 3)`` from the detector's triangulated ones.

    Joints the detector sees as they are (the identity rows of ``model_joints``) are
    kept; the others (:data:`TORSO_JOINTS` for BlazePose) are placed in the torso's
    frame (hips' middle, up to the shoulders' middle, left, forward; scaled by the torso's
    length) where the default template has them.
    """
    from torchcap.rig.template import Template

    out = np.asarray(detected, dtype=np.float64).copy()
    m = np.eye(16) if model_joints is None else np.asarray(model_joints, dtype=np.float64)
    unseen = [k for k in range(16) if not np.allclose(m[k], np.eye(16)[k])]
    if not unseen:
        return out
    ref = Template.default().bind_joints.detach().double().numpy()
    r_origin, r_axes, r_len = _torso_frame(ref)
    origin, axes, length = _torso_frame(out)
    for k in unseen:
        local = r_axes @ (ref[k] - r_origin) / r_len
        out[k] = origin + length * (axes.T @ local)
    return out


def anatomical_joints(detected: np.ndarray, vertices: np.ndarray, faces: np.ndarray
                      ) -> np.ndarray:
    """The detector's joints ``(16, 3)`` moved to the joints' centres, from the mesh.

    Both in the actor frame (``y`` up, metres). The limbs' joints go onto the limbs'
    axes measured on the mesh (:func:`torchcap.scan.limbs.centre_limb_joints`: the
    shoulder landmark on top of the shoulder comes down to the arm's axis) and the
    ankles to the skeleton's ankle height above the soles
    (:func:`torchcap.scan.limbs.place_ankles`). The torso's joints follow from these
    in :func:`model_skeleton`. BlazePose's hips and knees sit above the rig's along the
    thigh; they come down by the shares measured on synthetic walks
    (:func:`torchcap.scan.limbs.leg_joints`).
    """
    from torchcap.scan.limbs import centre_limb_joints, leg_joints, place_ankles

    return place_ankles(leg_joints(centre_limb_joints(detected, vertices, faces)), vertices,
                        up=1)


def _bounds(joints: np.ndarray) -> np.ndarray:
    """A box around the triangulated joints with room for hands, feet and head."""
    lo, hi = joints.min(0), joints.max(0)
    margin = BOX_MARGIN * float((hi - lo).max())
    return np.stack([lo - margin, hi + margin])


def build_template(source: FrameSource, out: str | os.PathLike[str],
                   options: BuildOptions = BuildOptions(),  # noqa: B008 (frozen)
                   *, config: Config | None = None, detector: str | None = None,
                   log: Callable[[str], Any] | None = None) -> BuildResult:
    """Build a rigged template from an orbit video (module doc).

    Args:
        source: The video's frames.
        out: The output folder (created).
        options: :class:`BuildOptions`.
        config: Segmentation settings (``silhouette`` section; default config).
        detector: Detector spec file (default BlazePose).
        log: Receives one-line messages.

    Returns:
        The :class:`BuildResult`.

    Raises:
        TorchcapError: With a one-line message: too few frames, nobody in the video,
            a camera that does not move (nothing registers), joints that cannot be
            triangulated, a pose outside the joint limits, an empty hull.
    """
    from torchcap.detect.pipeline import JointDetector
    from torchcap.io.gltf import save_gltf_template
    from torchcap.rig.heat_weights import compute_skin_weights
    from torchcap.rig.template import Template
    from torchcap.scan.colour import vertex_colours
    from torchcap.scan.consistency import check_views
    from torchcap.scan.hull import carve
    from torchcap.scan.mesh import hull_mesh
    from torchcap.scan.triangulate import triangulate_joints
    from torchcap.silhouette.stage import resize_prob

    say = log or (lambda _m: None)
    check_height(options.height)
    cfg = config or Config()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    warnings: list[str] = []

    t0 = time.perf_counter()
    pick, chosen = pick_frames(iter(source), options.frames, num_frames=source.count)
    timings["frames"] = time.perf_counter() - t0
    order = pick.indices
    say(f"template: {len(order)} frames picked from {len(pick.all_sharpness)}")

    t0 = time.perf_counter()
    det = JointDetector.from_spec(detector, segmentation=True).run(
        ArrayFrames([chosen[i] for i in order], source.fps, source.name), segmentation=True)
    timings["detect"] = time.perf_counter() - t0
    valid = np.asarray(det.valid, dtype=bool)
    if not valid.any():
        raise InputFileError(f"{source.name}: nobody was found in the {len(order)} frames "
                             "picked; film the actor, whole body in view")

    t0 = time.perf_counter()
    sfm = reconstruct(chosen, root / WORK_DIR)
    timings["sfm"] = time.perf_counter() - t0
    say(f"template: {len(sfm.frames)} of {sfm.attempted} frames registered, reprojection "
        f"{sfm.reprojection_px:.2f} px")
    slot = {f: k for k, f in enumerate(order)}
    views = [slot[f] for f in sfm.frames]

    t0 = time.perf_counter()
    h, w = source.height, source.width
    seg = det.segmentation
    masks = np.zeros((len(views), h, w), dtype=bool)
    for k, v in enumerate(views):
        if not valid[v] or seg is None:
            continue
        prob = resize_prob(np.asarray(seg[v]), w, h)
        masks[k] = frame_silhouette(chosen[order[v]], prob, det.joints2d[v], det.conf2d[v], cfg)
    timings["silhouettes"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    conf = np.where(valid[views, None], det.conf2d[views], 0.0)
    tri = triangulate_joints(det.joints2d[views], conf, sfm.K, sfm.R, sfm.t,
                             threshold_px=options.threshold_px)
    timings["joints"] = time.perf_counter() - t0
    missing = [JOINT_NAMES[j] for j in range(16) if not np.isfinite(tri.joints[j]).all()]
    if missing:
        raise InputFileError(f"could not triangulate {', '.join(missing)} from the registered "
                             "views; film the whole body, still, from every side")

    t0 = time.perf_counter()
    box = _bounds(tri.joints)
    share, flagged = check_views(masks, sfm.K, sfm.R, sfm.t, box)
    moved = [sfm.frames[int(i)] for i in flagged]
    timings["consistency"] = time.perf_counter() - t0
    keep = np.ones(len(views), dtype=bool)
    keep[flagged] = False
    if moved:
        warnings.append(f"the actor seems to have moved in frames {', '.join(map(str, moved))}: "
                        "their silhouettes reach where most views carve the shape away (or "
                        "their segmentation failed); the shape is carved without them")
        say(f"template: warning: {warnings[-1]}")
    if keep.sum() < max(MIN_FRAMES, len(views) // 2):
        raise InputFileError(
            f"the actor moved in {len(moved)} of {len(views)} registered frames (their "
            "silhouettes disagree with the others'); stand still in a T-pose or an A-pose "
            "for the whole orbit")
    t0 = time.perf_counter()
    carving = {"resolution": options.resolution,
               "coarse": max(2, options.resolution // 2**HULL_LEVELS)}
    hull = carve(masks[keep], sfm.K, sfm.R[keep], sfm.t[keep], box,
                 tolerance=options.tolerance, **carving)
    if options.hand_tolerance > options.tolerance:
        loose = carve(masks[keep], sfm.K, sfm.R[keep], sfm.t[keep], box,
                      tolerance=min(options.hand_tolerance, int(keep.sum()) - 1), **carving)
        hull = with_hands(hull, loose, tri.joints)
    timings["hull"] = time.perf_counter() - t0
    target = options.target_vertices or Template.default().num_vertices
    t0 = time.perf_counter()
    verts, faces = hull_mesh(hull, target_vertices=target)
    from torchcap.io.masks import pack_masks

    arrays: dict[str, Any] = {**pack_masks(masks), "frames": np.asarray(sfm.frames),
                              "uncovered": share, "kept": keep}
    with atomic_path(root / WORK_DIR / SILHOUETTES_NAME) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    frame = actor_frame(tri.joints, height=options.height, surface=verts)
    verts_actor = frame.apply(verts)
    if options.limb_aspect is not None:
        from torchcap.scan.limb_depth import limit_limb_depth

        verts_actor = limit_limb_depth(verts_actor, frame.apply(tri.joints),
                                       max_aspect=options.limb_aspect)
        verts = (verts_actor / frame.scale) @ frame.rotation + frame.origin
    timings["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rgb = np.stack([cv2.cvtColor(chosen[order[v]], cv2.COLOR_BGR2RGB) for v in views])
    colours, seen = vertex_colours(verts, faces, rgb[keep], sfm.K, sfm.R[keep], sfm.t[keep])
    timings["colour"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    verts_body = to_body(verts_actor, "y_up")
    seen = anatomical_joints(frame.apply(tri.joints), verts_actor, faces)
    own = model_skeleton(seen, det.model_joints)
    joints_body = rig_joints(to_body(own, "y_up"))
    weights = compute_skin_weights(verts_body, faces, joints_body)
    template = Template.from_bind_pose(torch.as_tensor(verts_body), torch.as_tensor(faces),
                                       torch.as_tensor(joints_body), torch.as_tensor(weights),
                                       vertex_colors=torch.as_tensor(colours), name=options.name)
    timings["rig"] = time.perf_counter() - t0

    files = [save_gltf_template(root / TEMPLATE_NAME, template)]
    files.append(_contact_sheet(template, root / SHEET_NAME))
    body_height = float(verts_body[:, 1].max() - verts_body[:, 1].min())
    figures: dict[str, Any] = {
        "frames_picked": len(order), "frames_registered": len(sfm.frames),
        "registered_share": sfm.registered_share, "reprojection_px": sfm.reprojection_px,
        "joint_error_px": [float(e) for e in tri.error_px],
        "joint_views": [int(n) for n in tri.inliers.sum(1)],
        "vertices": int(len(verts)), "faces": int(len(faces)),
        "vertices_unseen": int((seen == 0).sum()), "height_m": body_height,
        "scale_from": frame.scale_from,
        "scale_error": 0.0 if frame.scale_from == "height" else HEIGHT_SPREAD,
        "moved_frames": moved,
        "uncovered_share": {str(f): float(x) for f, x in zip(sfm.frames, share, strict=True)},
    }
    timings["total"] = sum(timings.values())
    doc = {"format": "torchcap-template-build", "version": 1, "input": source.name,
           "size": [w, h], "options": {k: getattr(options, k) for k in
                                       ("frames", "height", "resolution", "target_vertices",
                                        "threshold_px", "tolerance", "limb_aspect",
                                        "hand_tolerance")},
           "cameras": {"frames": sfm.frames, "K": sfm.K.tolist(), "distortion": sfm.distortion,
                       "R": sfm.R.tolist(), "t": sfm.t.tolist(),
                       "convention": "SfM world: p_cam = R p_world + t"},
           "actor_frame": {"rotation": frame.rotation.tolist(), "origin": frame.origin.tolist(),
                           "scale": frame.scale,
                           "convention": "p_actor = scale * rotation @ (p_world - origin); "
                                         "y up, the actor facing +z, metres"},
           "quality": figures, "timings": timings, "warnings": warnings}
    path = root / BUILD_JSON_NAME
    atomic_write_bytes(path, (json.dumps(doc, indent=1) + "\n").encode("utf-8"))
    files.append(path)
    return BuildResult(root, files, template, sfm, frame, figures, timings, warnings)


def _contact_sheet(template: Any, path: Path) -> Path:
    from torchcap.render.contact_sheet import contact_sheet, render_views, save_png

    views = render_views(template, views=("front", "side", "back"))
    return save_png(path, contact_sheet(views, 3, ["front", "side", "back"]))


__all__ = ["BUILD_JSON_NAME", "SHEET_NAME", "TEMPLATE_NAME", "WORK_DIR", "ArrayFrames",
           "BuildOptions", "BuildResult", "anatomical_joints", "build_template",
           "frame_silhouette", "hand_region", "skeleton_mask", "with_hands"]
