"""The silhouette stage: model masks, trimaps and segmentation for a whole clip.

Functional core of stage 4, used by ``torchcap fit --stages pose,silhouette``
and ``torchcap segment``:

* :func:`frame_masks` gives a rendered frame's model mask ``M`` (the posed
  template rasterised inside the box of its projection by the model render
  service, :class:`~torchcap.render.model.ModelView`) and its skeleton mask
  ``R`` (bones as capsules, :func:`~torchcap.render.skeleton_mask`, radius from
  :func:`~torchcap.silhouette.trimap.radii_for`); :func:`model_masks` yields
  them for a whole clip.
* :func:`extract_silhouettes` (a loop over :class:`ClipSegmenter`) builds each frame's trimap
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
from torchcap.eval.metrics import silhouette_iou
from torchcap.io.video import open_video_writer
from torchcap.render.model import ModelRenderer, ModelView
from torchcap.render.silhouette import skeleton_mask
from torchcap.rig.template import Template
from torchcap.silhouette.grabcut import DEFAULT_MARGIN_PX, grabcut_opencv, postprocess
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


def frame_masks(view: ModelView, config: SilhouetteConfig) -> FrameMasks:
    """The model mask ``M`` and skeleton mask ``R`` of one rendered frame.

    ``R``'s bone radius is ``radii_for(M, config)[0]`` (a fraction of the
    person's height in pixels). Joints behind the camera are left out of
    ``R``; ``R`` is empty where ``M`` is.

    Args:
        view: The frame's :class:`~torchcap.render.model.ModelView`.
        config: ``bone_radius`` (and the other fractions, unused here).

    Returns:
        ``(M, R)``, bool ``(H, W)`` each.
    """
    m = view.mask()
    r = np.zeros_like(m)
    if m.any():
        camera = view.camera
        bone_px = radii_for(m, config)[0]
        ok = view.joints[:, 2] > MIN_DEPTH_M
        r = skeleton_mask(view.joints2d, (camera.width, camera.height), bone_px,
                          valid=ok).cpu().numpy()
    return m, r


def model_masks(
    template: Template,
    params: torch.Tensor | np.ndarray,
    camera: Camera,
    config: SilhouetteConfig = SilhouetteConfig(),  # noqa: B008 (frozen dataclass)
) -> Iterator[FrameMasks]:
    """Per frame, the model mask ``M`` and the skeleton mask ``R`` of the posed template.

    The template is posed and rasterised by the model render service
    (:class:`~torchcap.render.model.ModelRenderer`), lazily;
    :func:`frame_masks` gives each frame's pair.

    Args:
        template: The actor template.
        params: Pose parameters ``(N, 33)``, camera frame.
        camera: The camera (the masks have its size).
        config: ``bone_radius`` (and the other fractions, unused here).

    Yields:
        ``(M, R)``, bool ``(H, W)`` each, for frames ``0 .. N - 1``.

    Raises:
        ShapeError: If ``params`` is not ``(N, 33)`` or not finite.
    """
    renderer = ModelRenderer(template, camera, params, normals=False)
    for i in range(len(renderer)):
        yield frame_masks(renderer.view(i), config)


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
    total = _count(frames)
    nm = _count(masks)
    seg = ClipSegmenter(config, segmenter, prob=prob, num_frames=total if total is not None else nm,
                        seed=seed, margin_px=margin_px, done=done, on_chunk=on_chunk, chunk=chunk)
    for i, (frame, pair) in enumerate(_pairs(frames, masks)):
        seg.add(frame, pair[0], pair[1])
        if progress is not None:
            progress(i + 1, total)
    return seg.result()


class ClipSegmenter:
    """The silhouette stage frame by frame: feed each frame with its ``(M, R)``, in order.

    :func:`extract_silhouettes` is a loop over :meth:`add`; ``torchcap fit``
    calls :meth:`add` inside its frame passes, where the overlay reads the same
    rendered views. Arguments as :func:`extract_silhouettes`; ``num_frames`` is
    the clip's length for the check of ``prob`` (``None``: unknown).

    Raises:
        ConfigError: If ``segmenter`` is unknown, ``chunk < 1`` or ``done`` was made
            by the other segmenter.
        ShapeError: If ``prob`` or ``done`` is malformed, or disagrees with ``num_frames``.
    """

    def __init__(
        self,
        config: SilhouetteConfig = SilhouetteConfig(),  # noqa: B008 (frozen dataclass)
        segmenter: str = "torchcap",
        *,
        prob: np.ndarray | None = None,
        num_frames: int | None = None,
        seed: int = 0,
        margin_px: int = DEFAULT_MARGIN_PX,
        done: SilhouetteResult | None = None,
        on_chunk: Callable[[int, SilhouetteResult], None] | None = None,
        chunk: int = CHUNK_FRAMES,
    ) -> None:
        self.name = check_segmenter(segmenter)
        self.config, self.seed, self.margin_px = config, seed, margin_px
        self.probs: np.ndarray | None = None
        if prob is not None:
            self.probs = np.asarray(prob)
            if self.probs.ndim != 3:
                raise ShapeError(f"prob must be (N, H', W') person probabilities, got "
                                 f"{self.probs.shape}")
            if num_frames is not None and self.probs.shape[0] != num_frames:
                raise ShapeError(f"{num_frames} frames but {self.probs.shape[0]} "
                                 "person-probability maps; give one map per frame "
                                 "(detections.npz of this video)")
        self.use_prob = (self.probs is not None and self.name == "torchcap"
                         and config.person_prob_weight > 0)
        if chunk < 1:
            raise ConfigError(f"chunk must be >= 1, got {chunk}")
        self.chunk, self.on_chunk = chunk, on_chunk
        self.k_done = 0
        if done is not None:
            check_result(done)
            if done.segmenter != self.name:
                raise ConfigError(f"cannot resume {done.segmenter} silhouettes with the "
                                  f"{self.name} segmenter; start again without them")
            self.k_done = done.num_frames
        self.done = done
        self._out: list[np.ndarray] = []  # bit-packed silhouettes
        self._size: tuple[int, ...] | None = None
        self._fg: list[float] = []
        self._iou: list[float] = []
        self._status: list[int] = []
        self._prev_image: np.ndarray | None = None
        self._prev_mask: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        """Frames added so far."""
        return len(self._out)

    def needs_masks(self, i: int) -> bool:
        """Whether frame ``i`` is segmented (``False``: reused from ``done``; ``M`` unused)."""
        return i >= self.k_done

    def prime(self, frame: np.ndarray) -> None:
        """Take ``frame`` as the frame before the first one added (the motion cue's reference).

        A clip segmented in chunks primes each chunk with the frame before it, so the
        motion cue sees what it sees in one pass (:mod:`torchcap.fit.chunks`).

        Raises:
            ShapeError: If ``frame`` is not a uint8 BGR image, or frames were added already.
        """
        img = np.asarray(frame)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ShapeError(f"the priming frame must be a uint8 (H, W, 3) BGR image, got "
                             f"{img.dtype} {img.shape}")
        if self._out:
            raise ShapeError("prime the segmenter before the first frame is added")
        self._prev_image = img

    def add(self, frame: np.ndarray, m: np.ndarray | None, r: np.ndarray | None) -> np.ndarray:
        """Segment the next frame; return its silhouette, bool ``(H, W)``.

        Args:
            frame: BGR ``uint8 (H, W, 3)``.
            m: The model mask ``M``, bool ``(H, W)`` (may be ``None`` for a frame
                reused from ``done``, see :meth:`needs_masks`).
            r: The skeleton mask ``R``, or ``None``.

        Raises:
            ShapeError: On a wrong frame or mask shape, a frame size that changes,
                or a segmenter result of the wrong shape.
        """
        i = len(self._out)
        if m is None and i < self.k_done:
            m = np.zeros(np.asarray(frame).shape[:2], dtype=bool)
        if m is None:
            raise ShapeError(f"frame {i} is segmented and needs its model mask M")
        img, m, r = _check_frame_masks(i, frame, (m, r))
        if self._size is None:
            self._size = img.shape[:2]
        elif img.shape[:2] != self._size:
            raise ShapeError(f"frame {i} is {img.shape[1]}x{img.shape[0]} but frame 0 is "
                             f"{self._size[1]}x{self._size[0]}; every frame must have one size")
        done = self.done
        if done is not None and i < self.k_done:
            if (done.height, done.width) != img.shape[:2]:
                raise ShapeError(f"the silhouettes to resume from are {done.width}x"
                                 f"{done.height} but the frames {img.shape[1]}x{img.shape[0]}")
            self._out.append(done.packed[i])
            self._fg.append(float(done.fg_fraction[i]))
            self._iou.append(float(done.model_iou[i]))
            self._status.append(int(done.status[i]))
            s = done.mask(i)
            if self._status[-1] != STATUS_EMPTY:
                self._prev_mask = s
            self._prev_image = img
            return s
        s, code = self._segment(i, img, m, r)
        self._out.append(np.packbits(s, axis=-1))
        self._fg.append(float(np.count_nonzero(s)) / s.size if s.size else 0.0)
        self._iou.append(float(silhouette_iou(m, s)))
        self._status.append(code)
        self._prev_image = img
        if self.on_chunk is not None and (i + 1) % self.chunk == 0:
            self.on_chunk(i + 1 - self.chunk, self._part(i + 1 - self.chunk, i + 1))
        return s

    def _segment(self, i: int, img: np.ndarray, m: np.ndarray, r: np.ndarray
                 ) -> tuple[np.ndarray, int]:
        if not m.any():
            if self._prev_mask is not None:
                return self._prev_mask.copy(), STATUS_REUSED
            return np.zeros(m.shape, dtype=bool), STATUS_EMPTY
        config = self.config
        _, erode_px, dilate_px = radii_for(m, config)
        trimap = make_trimap(m, r, erode_px, dilate_px)
        if self.name == "torchcap":
            probs = self.probs
            if probs is not None and i >= probs.shape[0]:
                raise ShapeError(f"more than {probs.shape[0]} frames but only "
                                 f"{probs.shape[0]} person-probability maps")
            p = (resize_prob(probs[i], img.shape[1], img.shape[0])
                 if self.use_prob and probs is not None else None)
            prev = self._prev_image
            prev = prev if prev is not None and prev.shape == img.shape else None
            s = segment_frame(img, trimap, prev_image=prev, prob=p, config=config,
                              seed=self.seed, margin_px=self.margin_px)
        else:
            s = postprocess(grabcut_opencv(img, trimap, iterations=OPENCV_ITERATIONS,
                                           margin_px=self.margin_px, seed=self.seed), trimap)
        s = np.asarray(s, dtype=bool)
        if s.shape != m.shape:
            raise ShapeError(f"frame {i}: the {self.name} segmenter returned shape {s.shape}, "
                             f"expected {m.shape}")
        self._prev_mask = s
        return s, STATUS_SEGMENTED

    def _part(self, a: int, b: int) -> SilhouetteResult:
        """The :class:`SilhouetteResult` of frames ``a .. b - 1``."""
        assert self._size is not None
        return SilhouetteResult(packed=np.stack(self._out[a:b]), width=int(self._size[1]),
                                fg_fraction=np.asarray(self._fg[a:b]),
                                model_iou=np.asarray(self._iou[a:b]),
                                status=np.asarray(self._status[a:b], dtype=np.int8),
                                segmenter=self.name)

    def result(self) -> SilhouetteResult:
        """The clip's silhouettes (the last, shorter chunk goes to ``on_chunk`` first), checked.

        Raises:
            ShapeError: If no frame was added, or the result is not valid.
        """
        n_out = len(self._out)
        if not self._out or self._size is None:
            raise ShapeError("no frames to segment; give at least one frame and its model mask")
        if self.on_chunk is not None and n_out % self.chunk and n_out > self.k_done:
            start = n_out - n_out % self.chunk
            self.on_chunk(start, self._part(start, n_out))
        result = self._part(0, n_out)
        check_result(result)
        return result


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
