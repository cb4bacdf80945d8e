"""Frame sources that stream: a video file (OpenCV/FFmpeg) or a folder of images.

Frames come one at a time as ``(H, W, 3)`` BGR uint8 arrays, so a long video is
never held in memory. Image folders are sorted by name with digit runs compared
as numbers (``frame2.png`` before ``frame10.png``).
"""

from __future__ import annotations

import os
import queue
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from torchcap.errors import InputFileError
from torchcap.timing import StageTimer

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_IMAGE_FPS = 30.0
# Magic bytes of common video containers: a file that has one but will not open is a
# video without frames (or truncated), not "some other file".
_CONTAINER_MAGIC = ((4, b"ftyp"), (0, b"\x1a\x45\xdf\xa3"), (0, b"RIFF"), (0, b"OggS"),
                    (0, b"FLV"), (0, b"\x00\x00\x01\xba"))


# FFmpeg's own console messages ("moov atom not found", a damaged frame's macroblocks) would
# precede ours. OpenCV reads the level once, when it first uses FFmpeg (a reader or a writer).
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


def _natural_key(name: str) -> list[Any]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _looks_like_video(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError:
        return False
    return any(head[o : o + len(m)] == m for o, m in _CONTAINER_MAGIC)


class FrameSource:
    """A sequence of frames with its size and rate.

    Attributes:
        name: The file or folder.
        width: Frame width in pixels.
        height: Frame height in pixels.
        fps: Frames per second.
        count: Number of frames (an estimate for videos; ``None`` if unknown).
    """

    name: str
    width: int
    height: int
    fps: float
    count: int | None

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield ``(H, W, 3)`` BGR uint8 frames in order."""
        raise NotImplementedError

    def preview(self, stop: int, step: int = 1) -> Iterator[tuple[int, np.ndarray]] | None:
        """Frames ``0, step, 2 step, ...`` before ``stop`` as ``(index, frame)``, read apart.

        The main pass is not disturbed. ``None`` when the source cannot look ahead.
        The subject scan of ``torchcap detect`` looks ahead with it
        (:func:`torchcap.detect.subject.scan_people`).
        """
        return None

    def close(self) -> None:
        """Release the underlying reader."""


class VideoFrames(FrameSource):
    """Frames of a video file decoded by OpenCV (FFmpeg backend).

    Args:
        path: The video file.
        start: First frame to yield.
        stop: Stop before this frame (``None``: the end).
        step: Yield every ``step``-th frame.

    Raises:
        InputFileError: If the file is missing, is a folder, is not a video or has no frames.
    """

    def __init__(self, path: str | os.PathLike[str], *, start: int = 0, stop: int | None = None,
                 step: int = 1) -> None:
        p = Path(path)
        self.name = str(p)
        if not p.exists():
            raise InputFileError(f"{p}: no such video file; check the path")
        if p.is_dir():
            raise InputFileError(f"{p} is a folder; pass a folder of images with --images")
        cap = cv2.VideoCapture(str(p))
        if not cap.isOpened():
            cap.release()
            if _looks_like_video(p):
                raise InputFileError(f"{p}: the video holds no decodable frames (empty or "
                                     "truncated); re-export it")
            raise InputFileError(f"{p}: not a video OpenCV/FFmpeg can decode; convert it to mp4 "
                                 "or pass a folder of images with --images")
        self._cap = cap
        self._path = p
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if np.isfinite(fps) and fps > 0 else DEFAULT_IMAGE_FPS
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.start, self.stop, self.step = int(start), stop, max(1, int(step))
        end = total if stop is None or total <= 0 else min(total, stop)
        self.count = len(range(self.start, end, self.step)) if total > 0 else None
        self._first: np.ndarray | None = self._read_first()

    def _read_first(self) -> np.ndarray:
        for _ in range(self.start):
            if not self._cap.grab():
                break
        ok, frame = self._cap.read()
        if not ok or frame is None:
            self._cap.release()
            what = "has no frames" if self.start == 0 else f"has no frame {self.start}"
            raise InputFileError(f"{self.name}: the video {what}")
        if frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        self.height, self.width = frame.shape[:2]
        return frame

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield ``(H, W, 3)`` BGR uint8 frames."""
        if self._first is None:
            raise InputFileError(f"{self.name}: a video source can be read once")
        frame: np.ndarray | None = self._first
        self._first = None
        index = self.start
        while frame is not None:
            yield frame
            frame = None
            for _ in range(self.step - 1):
                if not self._cap.grab():
                    return
            index += self.step
            if self.stop is not None and index >= self.stop:
                return
            ok, got = self._cap.read()
            if ok and got is not None:
                frame = got if got.ndim == 3 else cv2.cvtColor(got, cv2.COLOR_GRAY2BGR)

    def preview(self, stop: int, step: int = 1) -> Iterator[tuple[int, np.ndarray]] | None:
        """Frames of a second capture of the file (skipped frames are grabbed, not converted)."""
        return self._preview(stop, max(1, int(step)))

    def _preview(self, stop: int, step: int) -> Iterator[tuple[int, np.ndarray]]:
        cap = cv2.VideoCapture(str(self._path))
        try:
            for _ in range(self.start):
                if not cap.grab():
                    return
            for i in range(max(0, int(stop))):
                if not cap.grab():
                    return
                if i % (step * self.step):
                    continue
                ok, got = cap.retrieve()
                if not ok or got is None:
                    return
                yield i // self.step, got if got.ndim == 3 else cv2.cvtColor(got,
                                                                          cv2.COLOR_GRAY2BGR)
        finally:
            cap.release()

    def close(self) -> None:
        """Release the capture."""
        self._cap.release()


class ImageFrames(FrameSource):
    """Images of a folder, sorted by name, as frames.

    Args:
        folder: The folder.
        fps: Frame rate to record (images carry none).
        start: First image to yield.
        stop: Stop before this image.
        step: Yield every ``step``-th image.

    An image OpenCV cannot read is skipped: the frames are the readable images in
    order (frame ``i`` is the ``i``-th readable one), :attr:`unreadable` lists the
    skipped files as they are met, and :class:`~torchcap.media.reader.FrameReader`
    holds the run to the input rule (docs/formats.md, "Input frames").

    Raises:
        InputFileError: If the folder is missing, holds no images, none of the
            first images is readable, or an image has another size than the first.
    """

    def __init__(self, folder: str | os.PathLike[str], *, fps: float = DEFAULT_IMAGE_FPS,
                 start: int = 0, stop: int | None = None, step: int = 1) -> None:
        d = Path(folder)
        self.name = str(d)
        if not d.exists():
            raise InputFileError(f"{d}: no such folder of images; check the --images path")
        if not d.is_dir():
            raise InputFileError(f"{d} is not a folder; pass a video with --video")
        files = sorted((f for f in d.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES
                        and f.is_file()), key=lambda f: _natural_key(f.name))
        if not files:
            raise InputFileError(f"{d}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self.files = files[int(start) : stop : max(1, int(step))]
        if not self.files:
            raise InputFileError(f"{d}: no images in the selected range")
        self.fps = float(fps)
        self.count = len(self.files)
        self.unreadable: list[Path] = []
        """Images of the last pass that OpenCV could not read (skipped), in order."""
        first = None
        for f in self.files[:FIRST_IMAGE_TRIES]:
            first = _read_image(f)
            if first is not None:
                break
        if first is None:
            tried = min(len(self.files), FIRST_IMAGE_TRIES)
            raise InputFileError(f"{d}: none of the first {tried} images can be read (e.g. "
                                 f"{self.files[0].name}); check that they are image files")
        self.height, self.width = first.shape[:2]

    def preview(self, stop: int, step: int = 1) -> Iterator[tuple[int, np.ndarray]] | None:
        """Frames ``0, step, ...`` before ``stop``, numbered as the main pass numbers them.

        The images between are only checked for readability (a reduced decode), so
        that a skipped image shifts the numbers here as it does there.
        """
        return self._preview(int(stop), max(1, int(step)))

    def _preview(self, stop: int, step: int) -> Iterator[tuple[int, np.ndarray]]:
        index = 0
        for f in self.files:
            if index >= stop:
                return
            if index % step:
                ok = (_read_image(f, cv2.IMREAD_REDUCED_GRAYSCALE_8) is not None
                      or _read_image(f) is not None)  # tiny images have no reduced decode
                index += int(ok)
                continue
            img = _read_image(f)
            if img is not None and img.shape[:2] == (self.height, self.width):
                yield index, img
            index += int(img is not None)

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield ``(H, W, 3)`` BGR uint8 images, skipping the unreadable ones."""
        self.unreadable = []
        for f in self.files:
            img = _read_image(f)
            if img is None:
                self.unreadable.append(f)
                continue
            if img.shape[:2] != (self.height, self.width):
                raise InputFileError(f"{f}: image is {img.shape[1]}x{img.shape[0]}, the first "
                                     f"was {self.width}x{self.height}; frames need one size")
            yield img


FIRST_IMAGE_TRIES = 30
"""Images tried for the frame size before a folder is called unreadable."""


def _read_image(f: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """``cv2.imread``, ``None`` for a file it cannot read (also a folder or a vanished file)."""
    try:
        return cv2.imread(str(f), flags)
    except cv2.error:  # pragma: no cover - OpenCV reports unreadable files as None
        return None


def prefetch(frames: FrameSource, timer: StageTimer | None = None, depth: int = 4
             ) -> Iterator[np.ndarray]:
    """Decode frames in a background thread, ``depth`` ahead, while the caller works.

    OpenCV releases the GIL while decoding, so decoding overlaps with inference.
    Decode time is recorded under ``"decode"`` in ``timer`` (decoder thread time).

    Args:
        frames: The source.
        timer: Receives the decode times.
        depth: Frames decoded ahead (bounds memory).

    Yields:
        The frames in order; errors of the decoder are re-raised here.
    """
    q: queue.Queue[Any] = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    done = object()

    def work() -> None:
        it = iter(frames)
        try:
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    item: Any = next(it)
                except StopIteration:
                    break
                if timer is not None:
                    timer.add("decode", time.perf_counter() - t0)
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # handed to the consumer
            q.put(exc)
            return
        q.put(done)

    th = threading.Thread(target=work, name="torchcap-decode", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(timeout=0.05)


def timed(frames: FrameSource, timer: StageTimer) -> Iterator[np.ndarray]:
    """Iterate ``frames`` in this thread, recording decode times under ``"decode"``."""
    it = iter(frames)
    while True:
        t0 = time.perf_counter()
        try:
            frame = next(it)
        except StopIteration:
            return
        timer.add("decode", time.perf_counter() - t0)
        yield frame
