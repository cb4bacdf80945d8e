"""Choosing the subject: ``--subject auto | X,Y,W,H[@FRAME]``.

``auto`` (the default) scans the opening of the clip before tracking: the person detector
runs on every ``scan_every``-th frame of the first ``scan_frames`` (every
``scan_turn_every``-th of those samples also on the frame turned by 90, 180 and 270 degrees,
:func:`~torchcap.detect.people.find_people`). The people found are linked from sample to
sample into tracks (overlapping extents, or near centres, and similar torso colours). The
subject is the track with the largest sum over the samples of its extent's area (the
landmark ROI, a padded square), each sample's area counted by the share of it inside the
image (squared: :func:`seen_area`): the person seen longest and largest, whole. A passer-by
close to the camera, cut by the image border, counts for less than their extent. A clip
longer than the scan is not scanned past it, so that the input is decoded once more only for
its opening (a few hundred ms); the subject must appear there. When nobody is found in the
scan, the first person found later is taken.

A box ``X,Y,W,H`` (pixels, top-left corner and size) at frame ``FRAME`` (default
0) takes the person whose extent overlaps it most at that frame.

The choice is reported in the log and in ``detections.npz``
(``subject_rule``, ``subject_box``, ``subject_frame``).

Example:
    >>> parse_subject("auto").auto
    True
    >>> s = parse_subject("10,20,100,200@5")
    >>> s.box, s.frame, s.text
    ((10.0, 20.0, 100.0, 200.0), 5, '10,20,100,200@5')
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from torchcap.detect.identity import IdentityOptions, appearance_distance, torso_histogram
from torchcap.detect.people import TURNS, describe, find_people
from torchcap.detect.person import Detection, PersonDetector
from torchcap.detect.ssd import box_iou
from torchcap.errors import ConfigError, InputFileError

AUTO = "auto"

LINK_IOU = 0.2
"""Scan samples: a person continues a track whose last extent they overlap by this much ..."""

LINK_CENTRE = 0.5
"""... or whose last centre lies within this fraction of their extent's diagonal ..."""

LINK_APPEARANCE = 0.6
"""... with torso colours at most this far apart (Bhattacharyya distance)."""

LINK_GAP = 3
"""A track not continued for this many samples ends ..."""

REJOIN_APPEARANCE = 0.4
"""... but a person whose torso colours lie this near its last ones continues it wherever
they are (the subject left the frame and came back)."""


@dataclass(frozen=True)
class SubjectSpec:
    """A parsed ``--subject``.

    Attributes:
        box: ``(x, y, w, h)`` pixels, or ``None`` for ``auto``.
        frame: Frame of the box.
    """

    box: tuple[float, float, float, float] | None = None
    frame: int = 0

    @property
    def auto(self) -> bool:
        """Whether the subject is chosen automatically."""
        return self.box is None

    @property
    def text(self) -> str:
        """The flag's value, normalised (``auto`` or ``X,Y,W,H@FRAME``)."""
        if self.box is None:
            return AUTO
        return ",".join(f"{v:g}" for v in self.box) + f"@{self.frame}"

    def check(self, width: int, height: int, count: int | None = None) -> None:
        """Raise :class:`ConfigError` if the box misses the frame or its frame is past the clip.

        Args:
            width: Frame width.
            height: Frame height.
            count: Frames in the clip (``None``: unknown).
        """
        if self.box is None:
            return
        x, y, w, h = self.box
        if x >= width or y >= height or x + w <= 0 or y + h <= 0:
            raise ConfigError(f"--subject {self.text}: the box lies outside the {width}x{height} "
                              "frame; give X,Y,W,H in pixels of the frame (X,Y the top-left "
                              "corner)")
        if count is not None and self.frame >= count:
            raise ConfigError(f"--subject {self.text}: frame {self.frame} is past the clip's "
                              f"{count} frames; use @FRAME in 0..{count - 1}")


def parse_subject(text: str | None) -> SubjectSpec:
    """``auto`` or ``X,Y,W,H[@FRAME]`` to a :class:`SubjectSpec`.

    Raises:
        ConfigError: On anything else, a non-positive size or a negative frame.
    """
    if text is None or str(text).strip().lower() == AUTO:
        return SubjectSpec()
    raw = str(text).replace(" ", "")
    hint = "use auto or X,Y,W,H[@FRAME] in pixels, e.g. 420,80,200,560@0"
    box_text, _, frame_text = raw.partition("@")
    try:
        values = tuple(float(p) for p in box_text.split(","))
        frame = int(frame_text) if frame_text else 0
    except ValueError:
        raise ConfigError(f"--subject {text!r} is not understood; {hint}") from None
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--subject {text!r} needs four finite numbers; {hint}")
    if values[2] <= 0 or values[3] <= 0:
        raise ConfigError(f"--subject {text!r}: the box's width and height must be positive; "
                          f"{hint}")
    if frame < 0:
        raise ConfigError(f"--subject {text!r}: the frame must be >= 0; {hint}")
    return SubjectSpec((values[0], values[1], values[2], values[3]), frame)


@dataclass(frozen=True)
class SubjectOptions:
    """How the tracker finds and keeps its subject (the ``subject`` section of the config).

    Attributes:
        scan_frames: ``auto`` scans this many opening frames.
        scan_every: ... every this many frames.
        scan_turn_every: Every this many scan samples also search the turned frame.
        check_every: While tracking, the person detector looks for other people every this
            many frames (every frame while one overlaps the subject).
        turn_every: While the subject is lost, search the turned frame every this many
            frames (and whenever nobody is found upright).
        focus_radius: While another person crosses the subject and the landmark model fails
            on the plain crop, it runs again on a crop that keeps only the pixels within
            this many ROI sizes of the subject's last skeleton
            (:mod:`torchcap.detect.focus`); 0 turns that off.
        identity: The appearance and motion gates.
    """

    scan_frames: int = 90
    scan_every: int = 15
    scan_turn_every: int = 6
    check_every: int = 15
    turn_every: int = 10
    focus_radius: float = 0.08
    identity: IdentityOptions = field(default_factory=IdentityOptions)

    def check(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range option."""
        for name in ("scan_frames", "scan_every", "scan_turn_every", "check_every",
                     "turn_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"subject.{name} must be a positive integer, got {v!r}")
        r = self.focus_radius
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 <= r <= 1.0:
            raise ConfigError(f"subject.focus_radius must be in [0, 1], got {r!r}")
        o = self.identity
        for name, lo, hi in (("max_appearance", 0.0, 1.0), ("appearance_rate", 0.0, 1.0),
                             ("motion_gate", 0.0, 100.0), ("motion_growth", 0.0, 100.0)):
            v = getattr(o, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ConfigError(f"subject.{name} must be in [{lo:g}, {hi:g}], got {v!r}")
        if isinstance(o.reacquire_after, bool) or not isinstance(o.reacquire_after, int) \
                or o.reacquire_after < 0:
            raise ConfigError(f"subject.reacquire_after must be an integer >= 0, got "
                              f"{o.reacquire_after!r}")


def subject_options(section: Any) -> SubjectOptions:
    """:class:`SubjectOptions` from the config's ``subject`` section (any object with its keys).

    Raises:
        ConfigError: On an out-of-range value.
    """
    identity = IdentityOptions(
        max_appearance=float(section.max_appearance),
        appearance_rate=float(section.appearance_rate), motion_gate=float(section.motion_gate),
        motion_growth=float(section.motion_growth), reacquire_after=int(section.reacquire_after))
    out = SubjectOptions(scan_frames=int(section.scan_frames), scan_every=int(section.scan_every),
                         scan_turn_every=int(section.scan_turn_every),
                         check_every=int(section.check_every), turn_every=int(section.turn_every),
                         focus_radius=float(section.focus_radius), identity=identity)
    out.check()
    return out


def options_key(options: SubjectOptions) -> dict[str, Any]:
    """The options as a flat JSON-serialisable dict (for cache keys)."""
    return {"scan_frames": options.scan_frames, "scan_every": options.scan_every,
            "scan_turn_every": options.scan_turn_every, "check_every": options.check_every,
            "turn_every": options.turn_every, "focus_radius": options.focus_radius,
            **dataclasses.asdict(options.identity)}


def detection_torso(det: Detection) -> np.ndarray | None:
    """The torso quadrilateral ``(4, 2)`` of a BlazePose detection, or ``None``.

    BlazePose's detector keypoints are 0 mid-hip, 1 full-body scale point,
    2 mid-shoulder, 3 upper-body point; the torso is the band between the mid-hip
    and the mid-shoulder, 0.6 of their distance wide, shrunk by 15 % lengthwise.
    """
    k = det.keypoints
    if k.shape[0] < 3 or not np.isfinite(k[[0, 2]]).all():
        return None
    hip, shoulder = k[0], k[2]
    axis = shoulder - hip
    length = float(np.linalg.norm(axis))
    if length < 2.0:
        return None
    normal = np.array([-axis[1], axis[0]]) / length * 0.3 * length
    top, bottom = hip + 0.85 * axis, hip + 0.15 * axis
    return np.stack([top + normal, top - normal, bottom - normal, bottom + normal])


def detection_histogram(frame: np.ndarray, det: Detection) -> np.ndarray | None:
    """Torso histogram (:func:`~torchcap.detect.identity.torso_histogram`) of a detection."""
    quad = detection_torso(det)
    return None if quad is None else torso_histogram(frame, quad)


def seen_area(det: Detection, frame_size: tuple[int, int] | None) -> float:
    """A detection's weight in the ``auto`` rule, square pixels.

    The area of its extent inside the image times the share of the extent that is
    inside: ``inside^2 / area``. A person wholly in the frame counts their area.

    Args:
        det: The detection.
        frame_size: ``(W, H)`` of the frame; ``None`` counts the whole extent.
    """
    area = det.area
    if frame_size is None or area <= 0.0:
        return area
    w, h = frame_size
    x0, y0, x1, y1 = det.extent
    inside = max(min(x1, w) - max(x0, 0.0), 0.0) * max(min(y1, h) - max(y0, 0.0), 0.0)
    return inside * inside / area


@dataclass
class Track:
    """One person through the scan samples.

    Attributes:
        detections: ``(frame, detection)`` per sample where they were found.
        histograms: Torso histogram per sample (``None`` where the torso was not usable).
        frame_size: ``(W, H)`` of the frames, pixels (``None``: extents count whole).
    """

    detections: list[tuple[int, Detection]] = field(default_factory=list)
    histograms: list[np.ndarray | None] = field(default_factory=list)
    frame_size: tuple[int, int] | None = None

    @property
    def score(self) -> float:
        """Sum of the samples' :func:`seen_area`, square pixels."""
        return float(sum(seen_area(d, self.frame_size) for _, d in self.detections))

    @property
    def first(self) -> tuple[int, Detection]:
        """The earliest ``(frame, detection)``."""
        return self.detections[0]

    def last_histogram(self) -> np.ndarray | None:
        """The latest usable torso histogram."""
        return next((h for h in reversed(self.histograms) if h is not None), None)


def _links(track: Track, det: Detection, hist: np.ndarray | None) -> float:
    """How well ``det`` continues ``track`` (larger is better; < 0: not at all)."""
    _, last = track.detections[-1]
    iou = float(box_iou(np.array(last.extent), np.array([det.extent]))[0])
    x0, y0, x1, y1 = det.extent
    diag = math.hypot(x1 - x0, y1 - y0)
    near = float(np.linalg.norm(last.center - det.center)) <= LINK_CENTRE * diag
    if iou < LINK_IOU and not near:
        return -1.0
    prev = track.last_histogram()
    if prev is not None and hist is not None and appearance_distance(prev, hist) > \
            LINK_APPEARANCE:
        return -1.0
    return iou + (0.01 if near else 0.0)


def scan_people(detector: PersonDetector, samples: Iterable[tuple[int, np.ndarray]],
                options: SubjectOptions | None = None) -> list[Track]:
    """Link the people found on sampled frames into tracks (see the module docstring).

    Args:
        detector: The person detector.
        samples: ``(frame index, frame)`` in order.
        options: ``scan_turn_every``.

    Returns:
        The tracks, in the order they started.
    """
    o = options or SubjectOptions()
    tracks: list[Track] = []
    last_sample: list[int] = []
    for k, (i, frame) in enumerate(samples):
        turns = TURNS if k % o.scan_turn_every == 0 else (0,)
        people = find_people(detector, frame, turns)
        if not people and len(turns) == 1:
            people = find_people(detector, frame, TURNS)
        hists = [detection_histogram(frame, d) for d in people]
        taken: set[int] = set()
        pairs = sorted(((_links(t, d, h), ti, di) for ti, t in enumerate(tracks)
                        if k - last_sample[ti] <= LINK_GAP
                        for di, (d, h) in enumerate(zip(people, hists, strict=True))),
                       reverse=True)
        used_tracks: set[int] = set()
        for s, ti, di in pairs:
            if s < 0 or ti in used_tracks or di in taken:
                continue
            tracks[ti].detections.append((i, people[di]))
            tracks[ti].histograms.append(hists[di])
            last_sample[ti] = k
            used_tracks.add(ti)
            taken.add(di)
        for di, d in enumerate(people):
            if di in taken:
                continue
            h = hists[di]
            ended = [(appearance_distance(prev, h), ti) for ti, t in enumerate(tracks)
                     if ti not in used_tracks and k - last_sample[ti] > LINK_GAP
                     and h is not None and (prev := t.last_histogram()) is not None]
            ended = [(dist, ti) for dist, ti in ended if dist <= REJOIN_APPEARANCE]
            if ended:
                ti = min(ended)[1]
                tracks[ti].detections.append((i, d))
                tracks[ti].histograms.append(h)
                last_sample[ti] = k
                used_tracks.add(ti)
            else:
                tracks.append(Track([(i, d)], [h], (frame.shape[1], frame.shape[0])))
                last_sample.append(k)
    return tracks


@dataclass(frozen=True)
class SubjectChoice:
    """Who the tracker follows, and why.

    Attributes:
        rule: ``"auto"`` (the scan), ``"box"`` (``--subject X,Y,W,H@F``) or ``"first"``
            (``auto`` found nobody in the scan: the first person found is taken).
        frame: Frame of the choice (``-1`` for ``"first"`` until the tracker finds someone).
        detection: The chosen person's detection there (``None`` for ``"first"``).
        histogram: Their torso histogram there, or ``None``.
        candidates: People (tracks for ``auto``) the choice was made among.
    """

    rule: str
    frame: int
    detection: Detection | None
    histogram: np.ndarray | None
    candidates: int

    @property
    def box(self) -> tuple[float, float, float, float] | None:
        """``(x, y, w, h)`` of the chosen person's extent, pixels."""
        if self.detection is None:
            return None
        x0, y0, x1, y1 = self.detection.extent
        return (x0, y0, x1 - x0, y1 - y0)

    def describe(self) -> str:
        """One line for the log."""
        if self.detection is None:
            return "subject: nobody found in the opening scan; following the first person found"
        x, y, w, h = self.box or (0.0, 0.0, 0.0, 0.0)
        how = {"auto": f"the largest and longest seen of {self.candidates} people in the "
                       "opening scan",
               "box": f"the person overlapping --subject most of {self.candidates} found"}
        turned = f", found turned {self.detection.turn} deg" if self.detection.turn else ""
        return (f"subject: {how.get(self.rule, self.rule)}: box {x:.0f},{y:.0f},{w:.0f},{h:.0f} "
                f"at frame {self.frame}{turned}")


def choose_auto(tracks: list[Track]) -> SubjectChoice:
    """The ``auto`` rule over scanned tracks (largest summed seen area; ties: the earliest)."""
    if not tracks:
        return SubjectChoice("first", -1, None, None, 0)
    best = max(tracks, key=lambda t: (t.score, -t.first[0]))
    frame, det = best.first
    return SubjectChoice("auto", frame, det, best.histograms[0], len(tracks))


def choose_by_box(people: list[Detection], spec: SubjectSpec, frame: np.ndarray
                  ) -> SubjectChoice:
    """The person whose extent overlaps ``spec.box`` most at its frame.

    Raises:
        ConfigError: If it overlaps nobody; the message lists the people found.
    """
    assert spec.box is not None
    x, y, w, h = spec.box
    best, best_area = None, 0.0
    for d in people:
        x0, y0, x1, y1 = d.extent
        area = max(min(x1, x + w) - max(x0, x), 0.0) * max(min(y1, y + h) - max(y0, y), 0.0)
        if area > best_area:
            best, best_area = d, area
    if best is None:
        raise ConfigError(f"--subject {spec.text}: the box overlaps nobody at frame {spec.frame}; "
                          f"people found there (x,y,w,h): {describe(people)}")
    return SubjectChoice("box", spec.frame, best, detection_histogram(frame, best), len(people))


def choose_subject(detector: PersonDetector,
                   preview: Iterable[tuple[int, np.ndarray]] | None, spec: SubjectSpec,
                   options: SubjectOptions | None = None,
                   frame_at: np.ndarray | None = None) -> SubjectChoice:
    """Apply ``--subject``.

    Args:
        detector: The person detector.
        preview: For ``auto``, the scan's ``(index, frame)`` samples (``None``: the source
            cannot look ahead, the first person found is taken).
        spec: The parsed flag.
        options: Scan options.
        frame_at: For a box, the frame ``spec.frame``.

    Returns:
        The :class:`SubjectChoice`.

    Raises:
        ConfigError: If the box overlaps nobody.
        InputFileError: If the box's frame could not be read.
    """
    if spec.auto:
        if preview is None:
            return SubjectChoice("first", -1, None, None, 0)
        return choose_auto(scan_people(detector, preview, options))
    if frame_at is None:
        raise InputFileError(f"--subject {spec.text}: frame {spec.frame} could not be read")
    return choose_by_box(find_people(detector, frame_at, TURNS), spec, frame_at)
