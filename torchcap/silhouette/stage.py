"""The silhouette stage: model masks, trimaps and segmentation for a whole clip.

Functional core of stage 4, used by ``torchcap fit --stages pose,silhouette``
and ``torchcap segment``:

* :func:`model_masks` yields, per frame, the model mask ``M`` (the posed
  template rasterised with :func:`~torchcap.render.rasterize` inside the box
  of its projection, clipped to the image) and the skeleton mask ``R`` (bones
  as capsules, :func:`~torchcap.render.skeleton_mask`, radius from
  :func:`~torchcap.silhouette.trimap.radii_for`).
* :func:`extract_silhouettes` builds each frame's trimap
  (:func:`~torchcap.silhouette.trimap.make_trimap`) and segments it with
  torchcap's GrabCut (:func:`~torchcap.silhouette.segment.segment_frame`, the
  previous frame giving the motion cue) or OpenCV's
  (:func:`~torchcap.silhouette.grabcut.grabcut_opencv` then
  :func:`~torchcap.silhouette.grabcut.postprocess`).
* :func:`silhouette_arrays` gives the ``silhouettes.npz`` arrays
  (docs/formats.md) and :func:`write_silhouette_video` the contour video.

A frame whose ``M`` is empty (bad pose, person out of view) cannot be
segmented: it reuses the previous frame's silhouette (:data:`STATUS_REUSED`),
or gets an empty mask when there is none yet (:data:`STATUS_EMPTY`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from torchcap.camera.camera import Camera
from torchcap.config import SilhouetteConfig
from torchcap.errors import ConfigError, InputFileError, ShapeError
from torchcap.io.video import open_video_writer
from torchcap.render import projected_box, rasterize, skeleton_mask
from torchcap.rig.joints import NUM_PARAMS
from torchcap.rig.template import Template
from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, grabcut_opencv, postprocess
from torchcap.silhouette.masks import CroppedMasks
from torchcap.silhouette.segment import segment_frame
from torchcap.silhouette.trimap import make_trimap, radii_for

SEGMENTERS = ("torchcap", "opencv")
"""Valid ``segmenter`` names: torchcap's GrabCut with the motion cue, or OpenCV's."""

STATUS_SEGMENTED, STATUS_REUSED, STATUS_EMPTY = 0, 1, 2
"""Per-frame ``status`` codes: segmented; ``M`` empty, previous silhouette reused;
``M`` empty and no previous silhouette, empty mask."""

OPENCV_ITERATIONS = 5
"""GrabCut iterations of the OpenCV baseline."""

CONTOUR_COLOUR = (0, 255, 255)
"""BGR colour of the silhouette contour in ``silhouettes.mp4`` (yellow)."""

CONTOUR_PX = 2
"""Line width of the contour, pixels."""

CHUNK_FRAMES = 50
"""Frames per checkpoint of :func:`extract_silhouettes` (``on_chunk``)."""

POSE_CHUNK = 32
"""Frames skinned per call in :func:`model_masks` (bounds memory on long videos)."""

MIN_DEPTH_M = 1e-3
"""Joints and vertices nearer than this (camera ``z``, metres) count as behind the camera."""

FrameMasks = tuple[np.ndarray, "np.ndarray | None"]
"""``(M, R)`` of one frame: bool ``(H, W)`` each; ``R`` may be ``None`` (no skeleton)."""


@dataclass
class SilhouetteResult:
    """The silhouettes of a clip, kept bit-packed (8 pixels per byte) while the clip runs.

    Attributes:
        packed: ``(N, H, ceil(W / 8))`` uint8, the silhouettes packed along the
            rows with :func:`numpy.packbits` (as in ``silhouettes.npz``).
        width: Image width ``W`` in pixels.
        fg_fraction: ``(N,)`` float64, fraction of the image that is foreground.
        model_iou: ``(N,)`` float64, IoU of the model mask ``M`` and the
            silhouette (1 where both are empty).
        status: ``(N,)`` int8, :data:`STATUS_SEGMENTED`, :data:`STATUS_REUSED`
            or :data:`STATUS_EMPTY`.
        segmenter: The segmenter used (one of :data:`SEGMENTERS`).
    """

    packed: np.ndarray
    width: int
    fg_fraction: np.ndarray
    model_iou: np.ndarray
    status: np.ndarray
    segmenter: str

    @property
    def num_frames(self) -> int:
        """Number of frames ``N``."""
        return int(self.packed.shape[0])

    @property
    def height(self) -> int:
        """Image height ``H`` in pixels."""
        return int(self.packed.shape[1])

    def mask(self, i: int) -> np.ndarray:
        """Silhouette of frame ``i``, bool ``(H, W)``."""
        return np.unpackbits(self.packed[i], axis=-1, count=self.width).astype(bool)

    @property
    def masks(self) -> np.ndarray:
        """All silhouettes, bool ``(N, H, W)`` (unpacked: ``N·H·W`` bytes; see :meth:`mask`)."""
        return np.unpackbits(self.packed, axis=-1, count=self.width).astype(bool)


def check_segmenter(name: str) -> str:
    """Resolve a segmenter name (case-insensitive).

    Args:
        name: ``"torchcap"`` or ``"opencv"``.

    Returns:
        The canonical name.

    Raises:
        ConfigError: If the name is unknown (the message lists the valid ones).

    Example:
        >>> check_segmenter("OpenCV")
        'opencv'
    """
    key = str(name).strip().lower()
    if key not in SEGMENTERS:
        raise ConfigError(f"unknown segmenter {name!r}; valid segmenters: {', '.join(SEGMENTERS)}")
    return key


def model_mask(verts: torch.Tensor, faces: torch.Tensor, camera: Camera) -> np.ndarray:
    """Rasterise a posed mesh into a full-frame mask, working in its projected box only.

    Args:
        verts: Camera-frame vertices ``(V, 3)``.
        faces: Triangles ``(F, 3)``.
        camera: The camera (its size is the mask's).

    Returns:
        ``M``, bool ``(H, W)``; all ``False`` when the mesh is behind the camera
        or outside the image.

    Raises:
        ShapeError: If the vertices are not finite or shapes are wrong.
    """
    out = np.zeros((camera.height, camera.width), dtype=bool)
    box = projected_box(verts, camera, near=MIN_DEPTH_M)
    if box is None:
        return out
    x0, y0, x1, y1 = box
    frags = rasterize(verts, faces, camera.crop(box))
    out[y0:y1, x0:x1] = frags.mask.detach().cpu().numpy()
    return out


def model_masks(
    template: Template,
    params: torch.Tensor | np.ndarray,
    camera: Camera,
    config: SilhouetteConfig = SilhouetteConfig(),  # noqa: B008 (frozen dataclass)
    *,
    given: CroppedMasks | None = None,
) -> Iterator[FrameMasks]:
    """Per frame, the model mask ``M`` and the skeleton mask ``R`` of the posed template.

    ``R``'s bone radius is ``radii_for(M, config)[0]`` (a fraction of the
    person's height in pixels). Joints behind the camera are left out of
    ``R``; ``R`` is empty where ``M`` is. Frames are posed
    :data:`POSE_CHUNK` at a time, lazily.

    Args:
        template: The actor template.
        params: Pose parameters ``(N, 33)``, camera frame.
        camera: The camera (the masks have its size).
        config: ``bone_radius`` (and the other fractions, unused here).
        given: ``M`` of the first ``len(given)`` frames, already rasterised
            (``torchcap fit`` keeps them from ``overlay.mp4``); the template is
            then only posed and rasterised for the frames beyond.

    Yields:
        ``(M, R)``, bool ``(H, W)`` each, for frames ``0 .. N - 1``.

    Raises:
        ShapeError: If ``params`` is not ``(N, 33)`` or not finite.
    """
    p = torch.as_tensor(np.asarray(params) if not isinstance(params, torch.Tensor) else params)
    if p.dim() != 2 or p.shape[1] != NUM_PARAMS:
        raise ShapeError(f"params must have shape (N, {NUM_PARAMS}), got {tuple(p.shape)}")
    if not bool(torch.isfinite(p).all()):
        frame = int(torch.nonzero(~torch.isfinite(p).all(1))[0, 0])
        raise ShapeError(f"params of frame {frame} are not finite (NaN or inf); fix the motion")
    if given is not None and (given.width, given.height) != (camera.width, camera.height):
        raise ShapeError(f"given model masks are {given.width}x{given.height} but the camera is "
                         f"{camera.width}x{camera.height}")
    known = 0 if given is None else len(given)
    dtype = template.vertices.dtype
    faces = template.faces
    size = (camera.width, camera.height)
    for start in range(0, int(p.shape[0]), POSE_CHUNK):
        chunk = p[start : start + POSE_CHUNK].to(dtype)
        verts: torch.Tensor | None = None  # posed only for frames without a given M
        with torch.no_grad():
            joints = template.skeleton(chunk).joints.to(camera.K.dtype)
            joints2d = camera.project(joints)
        for c in range(int(chunk.shape[0])):
            if given is not None and start + c < known:
                m = given.full(start + c)
            else:
                if verts is None:
                    with torch.no_grad():
                        verts = template.pose(chunk)
                m = model_mask(verts[c], faces, camera)
            r = np.zeros_like(m)
            if m.any():
                bone_px = radii_for(m, config)[0]
                ok = joints[c, :, 2] > MIN_DEPTH_M
                r = skeleton_mask(joints2d[c], size, bone_px, valid=ok).cpu().numpy()
            yield m, r


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 1.0


def resize_prob(prob: np.ndarray, width: int, height: int) -> np.ndarray:
    """A stored ``uint8`` person-probability map at the frame's size, float64 in ``[0, 1]``.

    Bilinear, as the stage feeds the maps of ``detections.npz`` to the segmenter.

    Args:
        prob: ``(H', W')`` map, 0-255 = 0-1.
        width: Frame width.
        height: Frame height.

    Returns:
        ``(height, width)`` float64.
    """
    p = cv2.resize(np.asarray(prob, dtype=np.uint8), (width, height),
                   interpolation=cv2.INTER_LINEAR)
    return p.astype(np.float64) / 255.0


def _count(x: Any) -> int | None:
    try:
        return len(x)
    except TypeError:
        return None


def _mismatch(n_frames: int, n_masks: int) -> ShapeError:
    return ShapeError(f"{n_frames} frames but {n_masks} model masks; give one model mask (and "
                      "pose) per frame of the video")


def _pairs(frames: Iterable[np.ndarray], masks: Iterable[FrameMasks]
           ) -> Iterator[tuple[np.ndarray, FrameMasks]]:
    """Zip frames and masks; raise naming both counts when one runs out first."""
    nf, nm = _count(frames), _count(masks)
    if nf is not None and nm is not None and nf != nm:
        raise _mismatch(nf, nm)
    fi, mi = iter(frames), iter(masks)
    done = 0
    while True:
        frame = next(fi, None)
        pair = next(mi, None)
        if frame is None and pair is None:
            return
        if frame is None:
            raise _mismatch(done, done + 1 + sum(1 for _ in mi))
        if pair is None:
            raise _mismatch(done + 1 + sum(1 for _ in fi), done)
        yield frame, pair
        done += 1


def _check_frame_masks(i: int, frame: np.ndarray, pair: FrameMasks
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    img = np.asarray(frame)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ShapeError(f"frame {i} must be a uint8 (H, W, 3) BGR image, got {img.dtype} "
                         f"{img.shape}")
    m = np.asarray(pair[0]).astype(bool, copy=False)
    r = np.zeros_like(m) if pair[1] is None else np.asarray(pair[1]).astype(bool, copy=False)
    if m.shape != img.shape[:2] or r.shape != m.shape:
        raise ShapeError(f"frame {i} is {img.shape[1]}x{img.shape[0]} but its model mask is "
                         f"{m.shape[1] if m.ndim == 2 else '?'}x{m.shape[0]} (skeleton mask "
                         f"{r.shape}); give masks at the frames' size")
    return img, m, r


def extract_silhouettes(
    frames: Iterable[np.ndarray],
    masks: Iterable[FrameMasks],
    config: SilhouetteConfig = SilhouetteConfig(),  # noqa: B008 (frozen dataclass)
    segmenter: str = "torchcap",
    *,
    prob: np.ndarray | None = None,
    progress: Callable[[int, int | None], None] | None = None,
    seed: int = 0,
    margin_px: int = DEFAULT_MARGIN_PX,
    done: SilhouetteResult | None = None,
    on_chunk: Callable[[int, SilhouetteResult], None] | None = None,
    chunk: int = CHUNK_FRAMES,
) -> SilhouetteResult:
    """Segment the person in every frame from the trimap of its model masks (module doc).

    Args:
        frames: ``N`` BGR ``uint8 (H, W, 3)`` frames (a list, or a frame source read once).
        masks: ``N`` pairs ``(M, R)`` of bool ``(H, W)`` masks, e.g.
            :func:`model_masks`; ``R`` may be ``None``.
        config: The trimap fractions and the segmenter's parameters.
        segmenter: ``"torchcap"`` (motion cue from the previous frame) or
            ``"opencv"`` (:data:`OPENCV_ITERATIONS` iterations of ``cv2.grabCut``).
        prob: Optional ``(N, H', W')`` uint8 person probabilities (0-255 = 0-1,
            ``detections.npz`` ``segmentation``), resized to the frame; used by
            ``"torchcap"`` when ``config.person_prob_weight > 0``.
        progress: Called as ``progress(done, total)`` after each frame (``total``
            ``None`` when ``frames`` has no length).
        seed: Seed of the k-means initialisations.
        margin_px: Crop margin around the trimap (``>= 0``).
        done: Silhouettes of the first ``k`` frames from an interrupted run, to
            resume from: they are reused as they are (their frames are still read,
            for the motion cue of frame ``k``), and segmenting starts at frame ``k``.
        on_chunk: Called as ``on_chunk(start, part)`` whenever frames
            ``start .. start + chunk - 1`` are complete (and for the last, shorter
            chunk), with ``part`` the :class:`SilhouetteResult` of those frames
            alone, for checkpoints; not called for chunks that are all in ``done``.
        chunk: Frames per ``on_chunk`` call (``>= 1``); chunks start at multiples of it.

    Returns:
        The :class:`SilhouetteResult`.

    Raises:
        ConfigError: If ``segmenter`` is unknown or a config value is out of range.
        ShapeError: If the frame and mask counts differ (naming both), a frame
            or mask has a wrong shape, ``prob`` has a wrong shape, or a result
            is not valid.
    """
    name = check_segmenter(segmenter)
    total = _count(frames)
    probs = None
    if prob is not None:
        probs = np.asarray(prob)
        if probs.ndim != 3:
            raise ShapeError(f"prob must be (N, H', W') person probabilities, got {probs.shape}")
        nm = _count(masks)
        n = total if total is not None else nm
        if n is not None and probs.shape[0] != n:
            raise ShapeError(f"{n} frames but {probs.shape[0]} person-probability maps; give one "
                             "map per frame (detections.npz of this video)")
    use_prob = probs is not None and name == "torchcap" and config.person_prob_weight > 0
    if chunk < 1:
        raise ConfigError(f"chunk must be >= 1, got {chunk}")
    k_done = 0
    if done is not None:
        check_result(done)
        if done.segmenter != name:
            raise ConfigError(f"cannot resume {done.segmenter} silhouettes with the {name} "
                              "segmenter; start again without them")
        k_done = done.num_frames
    out: list[np.ndarray] = []  # bit-packed silhouettes
    size: tuple[int, ...] | None = None
    fg_fraction: list[float] = []
    model_iou: list[float] = []
    status: list[int] = []
    prev_image: np.ndarray | None = None
    prev_mask: np.ndarray | None = None
    for i, (frame, pair) in enumerate(_pairs(frames, masks)):
        img, m, r = _check_frame_masks(i, frame, pair)
        if size is None:
            size = img.shape[:2]
        elif img.shape[:2] != size:
            raise ShapeError(f"frame {i} is {img.shape[1]}x{img.shape[0]} but frame 0 is "
                             f"{size[1]}x{size[0]}; every frame must have one size")
        if done is not None and i < k_done:
            if (done.height, done.width) != img.shape[:2]:
                raise ShapeError(f"the silhouettes to resume from are {done.width}x"
                                 f"{done.height} but the frames {img.shape[1]}x{img.shape[0]}")
            out.append(done.packed[i])
            fg_fraction.append(float(done.fg_fraction[i]))
            model_iou.append(float(done.model_iou[i]))
            status.append(int(done.status[i]))
            if status[-1] != STATUS_EMPTY:
                prev_mask = done.mask(i)
            prev_image = img
            if progress is not None:
                progress(i + 1, total)
            continue
        if not m.any():
            if prev_mask is not None:
                s, code = prev_mask.copy(), STATUS_REUSED
            else:
                s, code = np.zeros(m.shape, dtype=bool), STATUS_EMPTY
        else:
            _, erode_px, dilate_px = radii_for(m, config)
            trimap = make_trimap(m, r, erode_px, dilate_px)
            if name == "torchcap":
                if probs is not None and i >= probs.shape[0]:
                    raise ShapeError(f"more than {probs.shape[0]} frames but only "
                                     f"{probs.shape[0]} person-probability maps")
                p = (resize_prob(probs[i], img.shape[1], img.shape[0])
                     if use_prob and probs is not None else None)
                prev = prev_image if prev_image is not None and prev_image.shape == img.shape \
                    else None
                s = segment_frame(img, trimap, prev_image=prev, prob=p, config=config, seed=seed,
                                  margin_px=margin_px)
            else:
                s = postprocess(grabcut_opencv(img, trimap, iterations=OPENCV_ITERATIONS,
                                               margin_px=margin_px, seed=seed), trimap)
            s = np.asarray(s, dtype=bool)
            if s.shape != m.shape:
                raise ShapeError(f"frame {i}: the {name} segmenter returned shape {s.shape}, "
                                 f"expected {m.shape}")
            code = STATUS_SEGMENTED
            prev_mask = s
        out.append(np.packbits(s, axis=-1))
        fg_fraction.append(float(np.count_nonzero(s)) / s.size if s.size else 0.0)
        model_iou.append(_iou(m, s))
        status.append(code)
        prev_image = img
        if progress is not None:
            progress(i + 1, total)
        if on_chunk is not None and (i + 1) % chunk == 0:
            on_chunk(i + 1 - chunk, _part(out, fg_fraction, model_iou, status, i + 1 - chunk,
                                          i + 1, int(img.shape[1]), name))
    n_out = len(out)
    if on_chunk is not None and n_out % chunk and n_out > k_done and size is not None:
        start = n_out - n_out % chunk
        on_chunk(start, _part(out, fg_fraction, model_iou, status, start, n_out, int(size[1]),
                              name))
    if not out or size is None:
        raise ShapeError("no frames to segment; give at least one frame and its model mask")
    result = SilhouetteResult(packed=np.stack(out), width=int(size[1]),
                              fg_fraction=np.asarray(fg_fraction),
                              model_iou=np.asarray(model_iou),
                              status=np.asarray(status, dtype=np.int8), segmenter=name)
    check_result(result)
    return result


def _part(out: list[np.ndarray], fg: list[float], iou: list[float], status: list[int],
          a: int, b: int, width: int, segmenter: str) -> SilhouetteResult:
    """The :class:`SilhouetteResult` of frames ``a .. b - 1`` of the lists being built."""
    return SilhouetteResult(packed=np.stack(out[a:b]), width=width,
                            fg_fraction=np.asarray(fg[a:b]), model_iou=np.asarray(iou[a:b]),
                            status=np.asarray(status[a:b], dtype=np.int8), segmenter=segmenter)


def concat_results(parts: Sequence[SilhouetteResult]) -> SilhouetteResult:
    """Join consecutive :class:`SilhouetteResult` parts of one clip.

    Args:
        parts: At least one part, same segmenter and image size.

    Returns:
        The joined result.

    Raises:
        ShapeError: If there is no part, or they disagree in size or segmenter.
    """
    if not parts:
        raise ShapeError("no silhouette parts to join")
    first = parts[0]
    for p in parts[1:]:
        if (p.height, p.width, p.segmenter) != (first.height, first.width, first.segmenter):
            raise ShapeError("silhouette parts disagree in image size or segmenter")
    return SilhouetteResult(
        packed=np.concatenate([p.packed for p in parts]), width=first.width,
        fg_fraction=np.concatenate([p.fg_fraction for p in parts]),
        model_iou=np.concatenate([p.model_iou for p in parts]),
        status=np.concatenate([p.status for p in parts]).astype(np.int8),
        segmenter=first.segmenter)


def result_from_arrays(arrays: Any, where: str = "silhouettes.npz") -> SilhouetteResult:
    """A :class:`SilhouetteResult` from :func:`silhouette_arrays` arrays (e.g. an opened npz).

    Args:
        arrays: Mapping with the ``silhouettes.npz`` keys.
        where: File name for error messages.

    Returns:
        The checked result.

    Raises:
        InputFileError: If a key is missing.
        ShapeError: If the arrays are inconsistent.
    """
    try:
        shape = [int(v) for v in np.asarray(arrays["masks_shape"]).ravel()]
        result = SilhouetteResult(
            packed=np.asarray(arrays["masks"], dtype=np.uint8), width=shape[2],
            fg_fraction=np.asarray(arrays["fg_fraction"], dtype=np.float64),
            model_iou=np.asarray(arrays["model_iou"], dtype=np.float64),
            status=np.asarray(arrays["status"], dtype=np.int8),
            segmenter=str(arrays["segmenter"]))
    except (KeyError, IndexError) as e:
        raise InputFileError(f"{where}: missing or malformed {e}; expected silhouettes.npz "
                             "arrays (docs/formats.md)") from None
    check_result(result)
    return result


def check_result(result: SilhouetteResult) -> None:
    """Check a :class:`SilhouetteResult` before it is handed on (finite, shapes agree).

    Args:
        result: The result to check.

    Raises:
        ShapeError: On a wrong shape or dtype, a non-finite or out-of-range value.
    """
    m = np.asarray(result.packed)
    if m.ndim != 3 or m.dtype != np.uint8 or m.shape[2] != (int(result.width) + 7) // 8:
        raise ShapeError(f"packed silhouettes must be uint8 (N, H, ceil(W/8)) for W = "
                         f"{result.width}, got {m.dtype} {m.shape}")
    n = m.shape[0]
    for key in ("fg_fraction", "model_iou", "status"):
        v = np.asarray(getattr(result, key))
        if v.shape != (n,):
            raise ShapeError(f"silhouette {key} has shape {v.shape}, expected ({n},)")
        if not np.isfinite(v).all():
            frame = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ShapeError(f"silhouette {key} of frame {frame} is not finite (NaN or inf)")
    for key in ("fg_fraction", "model_iou"):
        v = np.asarray(getattr(result, key))
        if n and (v.min() < 0 or v.max() > 1):
            raise ShapeError(f"silhouette {key} must lie in [0, 1]")
    codes = {STATUS_SEGMENTED, STATUS_REUSED, STATUS_EMPTY}
    if not set(np.asarray(result.status).tolist()) <= codes:
        raise ShapeError(f"silhouette status codes must be in {sorted(codes)}")


def silhouette_arrays(result: SilhouetteResult, fps: float) -> dict[str, np.ndarray]:
    """The arrays of ``silhouettes.npz`` (docs/formats.md), checked.

    Args:
        result: The silhouettes.
        fps: Frame rate of the clip.

    Returns:
        ``masks``/``masks_shape`` (bit-packed), ``fg_fraction``, ``model_iou``,
        ``status``, ``image_size`` ``(W, H)``, ``fps`` and ``segmenter``.

    Raises:
        ShapeError: If the result is not valid.
    """
    check_result(result)
    n, h, w = result.num_frames, result.height, result.width
    arrays: dict[str, np.ndarray] = {"masks": np.asarray(result.packed, dtype=np.uint8),
              "masks_shape": np.asarray([n, h, w], dtype=np.int64)}
    arrays.update({
        "fg_fraction": np.asarray(result.fg_fraction, dtype=np.float64),
        "model_iou": np.asarray(result.model_iou, dtype=np.float64),
        "status": np.asarray(result.status, dtype=np.int8),
        "image_size": np.asarray([w, h], dtype=np.int64),
        "fps": np.asarray(float(fps)),
        "segmenter": np.asarray(result.segmenter),
    })
    return arrays


def draw_contour(frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Draw a mask's outer and inner contours on a BGR frame (in place) and return it.

    Args:
        frame: ``uint8 (H, W, 3)`` BGR.
        mask: Bool ``(H, W)``.

    Returns:
        ``frame``.
    """
    contours, _ = cv2.findContours(np.asarray(mask, dtype=np.uint8), cv2.RETR_LIST,
                                   cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(frame, contours, -1, CONTOUR_COLOUR, CONTOUR_PX, cv2.LINE_AA)
    return frame


def write_silhouette_video(
    path: str | os.PathLike[str],
    frames: Iterable[np.ndarray],
    masks: np.ndarray | SilhouetteResult,
    fps: float,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Write the contour video (mp4v): each silhouette's contour over its frame, atomically.

    Frames beyond ``len(masks)`` are not written.

    Args:
        path: Output file (``.mp4``).
        frames: The input frames, BGR ``uint8 (H, W, 3)``.
        masks: ``(N, H, W)`` bool silhouettes, or a :class:`SilhouetteResult`
            (unpacked one frame at a time).
        fps: Frame rate.
        progress: Called as ``progress(done, N)`` after each frame.

    Returns:
        The number of frames written.

    Raises:
        ShapeError: If ``masks`` is not ``(N, H, W)`` or a frame's size differs.
        InputFileError: If OpenCV cannot write the file.
    """
    if isinstance(masks, SilhouetteResult):
        n, h, w = masks.num_frames, masks.height, masks.width
        get: Callable[[int], np.ndarray] = masks.mask
    else:
        m = np.asarray(masks)
        if m.ndim != 3:
            raise ShapeError(f"masks must have shape (N, H, W), got {m.shape}")
        n, h, w = m.shape
        get = m.__getitem__
    written = 0
    with open_video_writer(path, w, h, fps) as writer:
        for i, frame in enumerate(frames):
            if i >= n:
                break
            if frame.shape[:2] != (h, w):
                raise ShapeError(f"frame {i} is {frame.shape[1]}x{frame.shape[0]} but the "
                                 f"silhouettes are {w}x{h}")
            writer.write(draw_contour(np.ascontiguousarray(frame.copy()), get(i)))
            written += 1
            if progress is not None:
                progress(written, n)
    return written


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-frame IoU of two mask stacks (1 where both are empty).

    Args:
        pred: ``(N, H, W)`` bool.
        gt: ``(N, H, W)`` bool.

    Returns:
        ``(N,)`` float64.

    Raises:
        ShapeError: If the shapes differ (naming both).
    """
    p, g = np.asarray(pred, dtype=bool), np.asarray(gt, dtype=bool)
    if p.shape != g.shape or p.ndim != 3:
        raise ShapeError(f"masks {p.shape} and ground-truth masks {g.shape} must share an "
                         "(N, H, W) shape")
    return np.asarray([_iou(a, b) for a, b in zip(p, g, strict=True)], dtype=np.float64)
