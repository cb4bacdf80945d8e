"""Frame-to-frame tracking of one person: detect, crop, regress, follow the ROI, keep identity.

The rules (MediaPipe's pose tracking, plus an identity):

- Between detections the next frame's ROI comes from this frame's landmarks
  (auxiliary landmarks C, S for BlazePose, else the confident keypoints' box).
  The ROI turns with the landmarks, so an upside-down subject stays upright in
  the crop.
- The subject is given as a :class:`~torchcap.detect.subject.SubjectChoice`
  (``--subject``), or, without one, is the first person found: the largest, or
  the one containing ``person=(x, y)``.
- When the subject is lost (the pose score drops below ``roi.min_score``, or
  the identity check fails) the person detector searches the frame, upright
  and, when it finds nobody upright or every ``subject.turn_every`` frames,
  turned by 90, 180 and 270 degrees (:func:`~torchcap.detect.people.find_people`).
  A person found is taken back only if they pass the identity gates
  (:class:`~torchcap.detect.identity.Identity`): their torso colours, and their
  position against the predicted one unless the subject has been gone for
  ``subject.reacquire_after`` frames. Failing both never passes. When nobody
  passes and someone covers the predicted place (the subject's own detection
  missing or merged with theirs), the landmark model also looks at the last ROI
  moved there; its pose counts only if its torso is clearly the subject's.
- While tracking, the detector looks for other people every
  ``subject.check_every`` frames, and every frame while one overlaps the
  subject. During such a crossing the tracked person must be the one of the
  overlapping people whose torso colours are nearest the subject's, and near
  enough (``subject.max_appearance``); the tracker switches to another who is,
  and otherwise flags the frame.
- Before a frame is flagged, or while someone crosses and the plain crop fails,
  the landmark model looks again at a focused crop (:mod:`torchcap.detect.focus`):
  the last clean frame's ROI and skeleton (nobody crossing, torso colours as
  clean), moved on at the clean frames' velocity, with everything farther than
  ``subject.focus_radius`` ROI sizes from that skeleton greyed out (the radius
  widening by :data:`FOCUS_GROWTH` per frame since). Its pose counts only if its
  torso is clearly the subject's.
- A frame without the subject is not valid, with a reason (:attr:`FramePose.status`):
  ``not_found`` (nobody, or nobody the landmark model accepts), ``occluded``
  (somebody else covers where the subject should be) or ``rejected_identity``
  (people were found, none of them the subject).
- A spec without a person detector starts (and restarts) from the whole frame,
  with no identity checks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchcap.detect.focus import focus_mask, focus_patch
from torchcap.detect.identity import (
    TORSO_NAMES,
    Identity,
    appearance_distance,
    torso_histogram,
    torso_quad,
)
from torchcap.detect.mapping import JointMapping, load_mapping
from torchcap.detect.people import TURNS, find_people
from torchcap.detect.person import Detection, PersonDetector, select_person
from torchcap.detect.regressor import CropLandmarks, JointRegressor, preprocess
from torchcap.detect.roi import (
    Roi,
    crop,
    crop_to_image,
    full_frame_roi,
    image_to_crop,
    normalize_angle,
    roi_from_box,
    roi_from_points,
    rotate_xy,
)
from torchcap.detect.seg_tta import augmentation_views, combine_views, scaled_roi
from torchcap.detect.ssd import box_iou
from torchcap.detect.subject import SubjectChoice, SubjectOptions, detection_histogram
from torchcap.errors import ShapeError
from torchcap.timing import StageTimer

MIN_ROI_PIXELS = 8.0
"""An ROI smaller than this (pixels) means the track is lost."""

TRACKED, NOT_FOUND, OCCLUDED, REJECTED = "tracked", "not_found", "occluded", "rejected_identity"
STATUSES = (TRACKED, NOT_FOUND, OCCLUDED, REJECTED)
"""Per-frame status of the subject (``reason`` in ``detections.npz``)."""
MISSING = STATUSES[1:]
"""The statuses of a frame without the subject."""

OWN_DISTANCE = 0.25
"""A detection whose ROI centre lies within this many ROI sizes of the tracked one is the
tracked person (the nearest such)."""

MAX_OTHERS = 8
"""Torso histograms of other people the tracker remembers."""

OTHER_MARGIN = 0.1
"""A person whose colours lie this much nearer a remembered other than the subject is them."""

CLEAN_APPEARANCE = 0.5
"""The subject's models learn only from frames this much (a fraction of ``max_appearance``)
nearer to them."""

FOCUS_VELOCITY_RATE = 0.3
"""Weight of each clean frame's ROI motion in the focused crops' velocity."""

FOCUS_GROWTH = 0.05
"""The focus widens by this fraction of ``subject.focus_radius`` per frame since the clean one."""

CROSS_IOU = 0.05
"""Another person overlapping the tracked landmarks' box by more than this is crossing."""


@dataclass(frozen=True)
class FramePose:
    """The tracked person in one frame (image pixels).

    Attributes:
        valid: Whether a person was found (pose score >= the spec's ``min_score``).
        score: Pose score of the best attempt (0 when nobody was detected).
        points: ``(L, 2)`` landmark positions, pixels; NaN when not valid.
        z: ``(L,)`` landmark depth in pixels relative to the hips (smaller = nearer), or
            ``None`` when the model has none; NaN when not valid.
        visibility: ``(L,)``; 0 when not valid.
        presence: ``(L,)``; 0 when not valid.
        world: ``(L3, 3)`` 3D landmarks in metres, axes aligned with the camera frame,
            or ``None``; NaN when not valid.
        roi: The crop used, or ``None`` when nobody was detected.
        segmentation: ``(h, w)`` person probability in the crop, or ``None``.
        detected: Whether the person detector ran on this frame.
        status: One of :data:`STATUSES`: ``tracked`` when valid, else why not.
    """

    valid: bool
    score: float
    points: np.ndarray
    z: np.ndarray | None
    visibility: np.ndarray
    presence: np.ndarray
    world: np.ndarray | None
    roi: Roi | None
    segmentation: np.ndarray | None
    detected: bool
    status: str = TRACKED

    def invalidated(self, status: str = NOT_FOUND) -> FramePose:
        """The same frame marked not valid (``status`` says why), landmarks blanked."""
        nan = np.full_like(self.points, np.nan)
        return FramePose(
            valid=False, score=self.score, points=nan,
            z=None if self.z is None else np.full_like(self.z, np.nan),
            visibility=np.zeros_like(self.visibility), presence=np.zeros_like(self.presence),
            world=None if self.world is None else np.full_like(self.world, np.nan),
            roi=self.roi, segmentation=None, detected=self.detected, status=status)


def frame_pose(out: CropLandmarks, i: int, roi: Roi, min_score: float, rotate_world: bool,
               detected: bool) -> FramePose:
    """Map crop ``i`` of a regressor output to image pixels.

    Args:
        out: The regressor output.
        i: Index in the batch.
        roi: The ROI crop ``i`` was taken from.
        min_score: Validity threshold on the pose score.
        rotate_world: Undo the ROI angle on the world landmarks' x, y.
        detected: Whether the ROI came from the detector on this frame.

    Returns:
        The :class:`FramePose` (blanked when the score is below ``min_score``).
    """
    pts = crop_to_image(out.points[i], roi)
    z = None if out.z is None else out.z[i] * roi.size * roi.aspect
    world = None
    if out.world is not None:
        world = rotate_xy(out.world[i], roi.theta) if rotate_world else out.world[i].copy()
    seg = None if out.segmentation is None else out.segmentation[i]
    score = float(out.score[i])
    pose = FramePose(valid=bool(score >= min_score), score=score, points=pts, z=z,
                     visibility=np.asarray(out.visibility[i], dtype=np.float64),
                     presence=np.asarray(out.presence[i], dtype=np.float64), world=world,
                     roi=roi, segmentation=seg, detected=detected)
    return pose if pose.valid else pose.invalidated()


def upright_turn(theta: float) -> int:
    """The quarter turn of the frame (degrees clockwise) that best stands a body up.

    ``theta`` is the body's ROI angle (0 for an upright body).
    """
    k = int(round(-normalize_angle(theta) / (math.pi / 2))) % 4
    return TURNS[k]


def _points_box(pose: FramePose, k: int) -> np.ndarray | None:
    """``(4,)`` bounds of a valid pose's first ``k`` landmarks, or ``None``."""
    pts = pose.points[:k]
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 2:
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.array([lo[0], lo[1], hi[0], hi[1]])


class PoseTracker:
    """Tracks one person through a sequence of frames.

    Args:
        regressor: The joint regressor.
        detector: The person detector, or ``None`` to start from the whole frame.
        person: ``(x, y)`` pixels picking the person to track on the first detection
            (used when there is no ``subject``).
        timer: Accumulates stage times (``crop``, ``model``, ``decode_output``, ``detector``,
            ``identity``).
        subject: Who to follow (``--subject``); ``None``: the first person found.
        options: The identity gates and search cadence.
        mapping: The spec's keypoints to torchcap's joints (focused crops); ``None``: read
            the spec's mapping file when first needed.
    """

    def __init__(self, regressor: JointRegressor, detector: PersonDetector | None = None, *,
                 person: Sequence[float] | None = None, timer: StageTimer | None = None,
                 subject: SubjectChoice | None = None,
                 options: SubjectOptions | None = None,
                 mapping: JointMapping | None = None) -> None:
        self.regressor = regressor
        self._mapping = mapping
        self.detector = detector
        self.spec = regressor.spec
        self.timer = timer if timer is not None else StageTimer()
        self.person = None if person is None else (float(person[0]), float(person[1]))
        self.aspect = self.spec.input.width / self.spec.input.height
        self.subject = subject
        self.options = options or SubjectOptions()
        names = list(self.spec.keypoints)
        self._torso = [names.index(n) for n in TORSO_NAMES] \
            if all(n in names for n in TORSO_NAMES) else None
        self.reset()

    def reset(self) -> None:
        """Forget the track: the next frame starts with a detection."""
        self._roi: Roi | None = None
        self._last_roi: Roi | None = None  # the latest ROI of a valid pose
        self._last_seen: tuple[float, float] | None = self.person
        self._index = -1
        self._last_check = -(10 ** 9)
        self._crossing = False
        self._fresh: np.ndarray | None = None  # a clean torso histogram of this frame
        self._track_model: np.ndarray | None = None  # the tracked torso's colours (landmarks)
        self._others: list[np.ndarray] = []  # colours of people seen not to be the subject
        self._focus: tuple[np.ndarray, Roi, int] | None = None  # a clean frame's joints, ROI
        self._focus_velocity = np.zeros(2)  # of the clean frames' ROI centres, pixels/frame
        self._pose_hist: tuple[FramePose, np.ndarray | None] | None = None  # this frame's
        self.identity: Identity | None = None
        c = self.subject
        if c is not None and c.detection is not None and self.detector is not None:
            roi = self.detector.roi(c.detection, self.aspect)
            self.identity = Identity(c.histogram, (roi.cx, roi.cy), roi.size, c.frame,
                                     self.options.identity)

    @property
    def frame_index(self) -> int:
        """Index of the last frame processed (``-1`` before the first)."""
        return self._index

    def detect_roi(self, frame: np.ndarray) -> Roi | None:
        """Run the person detector and return the chosen person's ROI (``None``: nobody).

        Without a person detector the ROI is the whole frame. No identity gating: the
        person containing ``person`` or last seen, else the largest (``--no-tracking``).
        """
        h, w = frame.shape[:2]
        if self.detector is None:
            inp = self.spec.input
            return full_frame_roi(w, h, inp.width, inp.height, inp.sample_offset)
        with self.timer.stage("detector"):
            found = self.detector(frame)
        chosen = select_person(found, self._last_seen)
        return None if chosen is None else self.detector.roi(chosen, self.aspect)

    def _landmarks(self, frame: np.ndarray, roi: Roi, detected: bool,
                   focus: np.ndarray | None = None, radius: float = 0.0) -> FramePose:
        """The landmark model on one ROI.

        ``focus``: ``(16, 2)`` joints (image pixels) whose surroundings within ``radius`` ROI
        sizes are kept, the rest of the crop greyed (:mod:`torchcap.detect.focus`).
        """
        inp = self.spec.input
        with self.timer.stage("crop"):
            patch = crop(frame, roi, inp.width, inp.height, inp.sample_offset)
            if focus is not None:  # the joints in the crop's pixels (crop's inverse)
                uv = image_to_crop(focus, roi) * (inp.width, inp.height) - inp.sample_offset
                patch = focus_patch(patch, focus_mask(uv, inp.width, inp.height,
                                                      radius * inp.height))
            tensor = preprocess(patch[None], self.spec)
        with self.timer.stage("model"):
            raw = self.regressor.run(tensor)
        with self.timer.stage("decode_output"):
            out = self.regressor.decode(raw)
            rotate = self.spec.world is not None and self.spec.world.rotate_with_roi
            pose = frame_pose(out, 0, roi, self.spec.roi.min_score, rotate, detected)
        if pose.valid and pose.segmentation is not None and self.spec.segmentation is not None:
            pose = self._augmented_segmentation(frame, roi, pose)
        return pose

    def _augmented_segmentation(self, frame: np.ndarray, roi: Roi, pose: FramePose) -> FramePose:
        """``pose`` with its person-probability map averaged over the spec's extra views."""
        seg_spec = self.spec.segmentation
        views = [] if seg_spec is None else augmentation_views(seg_spec.scales, seg_spec.flip)
        if not views or pose.segmentation is None:
            return pose
        inp = self.spec.input
        with self.timer.stage("crop"):
            patches = []
            for scale, mirrored in views:
                patch = crop(frame, scaled_roi(roi, scale), inp.width, inp.height,
                             inp.sample_offset)
                patches.append(patch[:, ::-1] if mirrored else patch)
            tensor = preprocess(np.stack(patches), self.spec)
        with self.timer.stage("segmentation_views"):
            extra = self.regressor.decode(self.regressor.run(tensor)).segmentation
        if extra is None:
            return pose
        with self.timer.stage("decode_output"):
            seg = combine_views(pose.segmentation, list(extra), roi, views)
        return dataclasses.replace(pose, segmentation=seg)

    def next_roi(self, pose: FramePose) -> Roi | None:
        """The ROI for the next frame from a valid pose, or ``None`` when it is unusable."""
        r = self.spec.roi
        if r.tracking == "auxiliary":
            roi = roi_from_points(pose.points[r.center], pose.points[r.scale_point], r.scale,
                                  self.aspect)
        else:
            k = self.spec.num_keypoints
            conf = pose.visibility[:k] * pose.presence[:k]
            good = pose.points[:k][conf >= r.min_visibility]
            if len(good) < 2:
                return None
            lo, hi = good.min(axis=0), good.max(axis=0)
            roi = roi_from_box(lo[0], lo[1], hi[0], hi[1], r.scale, self.aspect)
        if not all(math.isfinite(v) for v in roi[:4]) or roi.size < MIN_ROI_PIXELS:
            return None
        return roi

    # -- focused crops -------------------------------------------------------------------

    def _joints(self, pose: FramePose) -> np.ndarray:
        """``(16, 2)`` torchcap joints of a valid pose (image pixels)."""
        if self._mapping is None:
            self._mapping = load_mapping(self.spec.mapping, self.spec.keypoints)
        return self._mapping.positions(pose.points[:self.spec.num_keypoints])

    def _learn_focus(self, pose: FramePose, roi: Roi, i: int) -> None:
        """Keep a clean frame's skeleton and ROI, and follow the clean frames' motion.

        The velocity is a moving average (:data:`FOCUS_VELOCITY_RATE`) over clean frames at
        most two apart; frames the landmarks spent on somebody else never enter it.
        """
        if self._focus is not None:
            k = i - self._focus[2]
            if 0 < k <= 2:
                v = (roi.center - self._focus[1].center) / k
                a = FOCUS_VELOCITY_RATE
                self._focus_velocity = (1.0 - a) * self._focus_velocity + a * v
        self._focus = (self._joints(pose), roi, i)

    def _focused(self, frame: np.ndarray) -> FramePose | None:
        """The landmark model on a focused crop where the subject should be.

        The crop is the ROI of the last clean frame (a valid pose, nobody crossing, the
        torso as near the track's model as a clean frame), moved on at the clean frames'
        velocity; it keeps the pixels near that frame's skeleton, moved the same way
        (:mod:`torchcap.detect.focus`).

        Returns:
            The pose if it is valid and its torso is clearly the subject's
            (:meth:`_landmarks_are_subject`); ``None`` otherwise, when focused crops are off
            (``subject.focus_radius`` 0), without an identity, or when the last clean frame
            is more than ``reacquire_after`` frames old.
        """
        ident = self.identity
        if self.options.focus_radius <= 0 or ident is None or self._focus is None:
            return None
        joints, last, seen = self._focus
        if self._index - seen > ident.options.reacquire_after:
            return None
        here = last.center + self._focus_velocity * (self._index - seen)
        roi = last._replace(cx=float(here[0]), cy=float(here[1]))
        radius = self.options.focus_radius * (1.0 + FOCUS_GROWTH * (self._index - seen))
        pose = self._landmarks(frame, roi, True, joints + (here - last.center), radius)
        if not pose.valid or not self._landmarks_are_subject(self._hist(frame, pose=pose)):
            return None
        return pose

    # -- identity ------------------------------------------------------------------------

    def _hist(self, frame: np.ndarray, det: Detection | None = None,
              pose: FramePose | None = None) -> np.ndarray | None:
        """Torso histogram of a detection, else of a pose's landmarks.

        A pose's histogram is kept for the frame: the checks and :meth:`_accept` ask for
        the same pose's colours.
        """
        with self.timer.stage("identity"):
            if det is not None:
                return detection_histogram(frame, det)
            if pose is not None:
                memo = self._pose_hist
                if memo is not None and memo[0] is pose:
                    return memo[1]
                quad = torso_quad(pose.points, self._torso)
                hist = None if quad is None else torso_histogram(frame, quad)
                self._pose_hist = (pose, hist)
                return hist
        return None

    def _people(self, frame: np.ndarray, turned: bool, merge: bool) -> list[Detection]:
        """People upright; also turned when ``turned`` or nobody is upright.

        Unmerged (``merge`` False), one person may come as several detections at several
        turns: an upside-down person found upright has keypoints (and a torso band) in the
        wrong places, the same person found turned has them right, and the identity
        check picks.
        """
        assert self.detector is not None
        with self.timer.stage("detector"):
            people = find_people(self.detector, frame, (0,))
            if not people or turned:
                if merge:
                    return find_people(self.detector, frame, TURNS)
                people = people + self._turned_people(frame)
        return people

    def _turned_people(self, frame: np.ndarray) -> list[Detection]:
        """Everybody found at the turns 90, 180 and 270, not merged."""
        assert self.detector is not None
        return [d for t in TURNS[1:] for d in find_people(self.detector, frame, (t,))]

    def _center(self, det: Detection) -> np.ndarray:
        assert self.detector is not None
        return self.detector.roi(det, self.aspect).center

    def _search(self, frame: np.ndarray, i: int, failed: FramePose | None = None) -> FramePose:
        """Find the subject anew (detector, turned frames, identity gates)."""
        ident = self.identity
        lost = 0 if ident is None else ident.unseen(i)
        turned = lost > 0 and lost % self.options.turn_every == 0
        people = self._people(frame, turned, merge=ident is None)
        if not people:
            focused = self._focused(frame)
            if focused is not None:
                return focused
            return failed.invalidated(NOT_FOUND) if failed is not None else \
                self.nobody(NOT_FOUND)
        if ident is None:
            chosen = select_person(people, self._last_seen)
            assert chosen is not None
            hist = self._hist(frame, chosen)
        else:
            scored = [(d, self._hist(frame, d)) for d in people]
            ok = [(d, h) for d, h in scored if ident.accepts(h, self._center(d), i)
                  and not self._someone_else(h)]
            self._remember([h for d, h in scored if all(d is not k for k, _ in ok)])
            if not ok and not turned and any(d.turn == 0 for d in people):
                # Only others upright: the subject may be upside down or lying.
                with self.timer.stage("detector"):
                    turned_people = self._turned_people(frame)
                people = people + turned_people
                scored = [(d, self._hist(frame, d)) for d in turned_people]
                ok = [(d, h) for d, h in scored if ident.accepts(h, self._center(d), i)
                      and not self._someone_else(h)]
            if not ok:
                here = ident.predict(i)
                covered = any(d.contains(here) for d in people)
                if covered:
                    guess = self._at_prediction(frame, i, here)
                    if guess is not None:
                        self._crossing = True
                        return guess
                status = OCCLUDED if covered else REJECTED
                return failed.invalidated(status) if failed is not None else self.nobody(status)
            chosen, hist = min(ok, key=lambda dh: ident.distance(dh[1])
                               if dh[1] is not None else 1.0)
        assert self.detector is not None
        pose = self._landmarks(frame, self.detector.roi(chosen, self.aspect), True)
        if failed is not None and not pose.valid and failed.score > pose.score:
            return failed
        self._crossing = len(people) > 1
        if not self._torso_agrees(frame, pose):
            return self._focused(frame) or pose.invalidated(OCCLUDED)
        self._fresh = hist
        return pose

    def _at_prediction(self, frame: np.ndarray, i: int, here: np.ndarray) -> FramePose | None:
        """The subject's landmarks in the last ROI moved to ``here``, or ``None``.

        ``here`` is the identity's prediction for frame ``i``.

        While somebody covers the predicted place and the subject has been gone for fewer
        than ``reacquire_after`` frames, their detection may be missing or merged with the
        other person's. The landmark model runs on the last ROI moved to the prediction;
        its pose counts only if its own torso matches the track's model as closely as a
        clean frame and passes the identity (:meth:`_landmarks_are_subject`).
        """
        ident, last = self.identity, self._last_roi
        if ident is None or last is None or ident.unseen(i) >= ident.options.reacquire_after:
            return None
        roi = last._replace(cx=float(here[0]), cy=float(here[1]))
        guess = self._landmarks(frame, roi, True)
        if not guess.valid or not self._landmarks_are_subject(self._hist(frame, pose=guess)):
            return self._focused(frame)
        return guess

    def _remember(self, hists: Sequence[np.ndarray | None]) -> None:
        """Keep the torso colours of people found not to be the subject (the latest few)."""
        for h in hists:
            if h is not None:
                self._others.append(h)
        del self._others[:-MAX_OTHERS]

    def _someone_else(self, hist: np.ndarray | None) -> bool:
        """Whether colours lie clearly nearer one of the people seen not to be the subject."""
        if hist is None or not self._others or self.identity is None:
            return False
        nearest = min(appearance_distance(o, hist) for o in self._others)
        return nearest + OTHER_MARGIN < self.identity.distance(hist)

    def _torso_agrees(self, frame: np.ndarray, pose: FramePose) -> bool:
        """Whether a pose's landmark torso looks like the track's (always, without a model).

        A person in front of the subject can take the landmark model's crop: the
        detection was the subject's, the landmarks are the other person's.
        """
        if not pose.valid or self._track_model is None or self.identity is None:
            return True
        torso = self._hist(frame, pose=pose)
        return torso is None or appearance_distance(self._track_model, torso) <= \
            self.identity.options.max_appearance

    def _check(self, frame: np.ndarray, i: int, pose: FramePose) -> FramePose:
        """While tracking: watch the torso colours, look for other people, confirm identity.

        Every frame compares the tracked torso's colours with the track's own model
        (landmark torsos, learnt on clean frames). The person detector runs every
        ``check_every`` frames, every frame while another person overlaps the subject, and
        at once when the torso colours jump. Then the tracked person must pass the
        subject's appearance check (detector torsos), unless the landmark torso itself
        matches both the track's model (as closely as a clean frame) and the identity; if
        neither, the tracker takes a near person who does, or flags the frame ``occluded``.
        """
        o = self.options
        ident = self.identity
        if self.detector is None or ident is None:
            return pose
        torso = self._hist(frame, pose=pose)
        track = self._track_model
        jumped = track is not None and torso is not None and \
            appearance_distance(track, torso) > ident.options.max_appearance
        due = i - self._last_check >= o.check_every
        if not (self._crossing or jumped or due):
            self._learn_track(torso)
            return pose
        self._last_check = i
        box = _points_box(pose, self.spec.num_keypoints)
        here = self.next_roi(pose)
        if box is None or here is None:
            return pose
        with self.timer.stage("detector"):  # on the frame turned to stand the subject up
            people = find_people(self.detector, frame, (upright_turn(here.theta),))
        own, near_d = None, OWN_DISTANCE * here.size
        for d in people:
            dist = float(np.linalg.norm(self._center(d) - here.center))
            if dist <= near_d:
                own, near_d = d, dist
        others = [d for d in people if d is not own]
        overlap = box_iou(box, np.array([d.extent for d in others])) if others else np.zeros(0)
        crossing = [d for d, v in zip(others, overlap, strict=True) if v > CROSS_IOU]
        self._crossing = bool(crossing)
        hists: dict[int, np.ndarray | None] = {}

        def hist_of(d: Detection) -> np.ndarray | None:  # each person's torso, once
            if id(d) not in hists:
                hists[id(d)] = self._hist(frame, d)
            return hists[id(d)]

        self._remember([h for h in map(hist_of, crossing) if not ident.looks_like(h)])
        own_hist = self._hist(frame, own) if own is not None else None
        own_ok = ident.looks_like(own_hist) if own is not None else not jumped
        if own is not None and not crossing and not jumped and ident.distance(own_hist) <= \
                CLEAN_APPEARANCE * ident.options.max_appearance:
            self._fresh = own_hist
        if own_ok and not jumped:
            if not crossing:
                self._learn_track(torso)
            return pose
        if not own_ok and self._landmarks_are_subject(torso):
            # The detection near is someone else's, or the subject's seen badly (a body
            # upside down, half hidden): the landmark torso itself is the subject's.
            return pose
        if own_ok and own is not None:
            # The subject's own detection is here but the tracked torso changed colour: the
            # landmarks may have slid onto someone in front. Crop afresh from the detection.
            again = self._landmarks(frame, self.detector.roi(own, self.aspect), True)
            if again.valid and self._torso_agrees(frame, again):
                return again
            return self._focused(frame) or pose.invalidated(OCCLUDED)
        # The tracked person does not look like the subject: take the subject back from
        # the people near, or flag the frame.
        fits = [(ident.distance(h), d) for d, h in ((d, hist_of(d)) for d in others)
                if ident.looks_like(h) and ident.near(self._center(d), i)
                and not self._someone_else(h)]
        if not fits:
            return self._focused(frame) or pose.invalidated(OCCLUDED)
        assert self.detector is not None
        best = min(fits, key=lambda t: t[0])[1]
        switched = self._landmarks(frame, self.detector.roi(best, self.aspect), True)
        if switched.valid and self._torso_agrees(frame, switched):
            return switched
        return self._focused(frame) or pose.invalidated(OCCLUDED)

    def _landmarks_are_subject(self, torso: np.ndarray | None) -> bool:
        """Whether a landmark torso's colours are clearly the subject's.

        They must match both the track's model (as closely as a clean frame,
        :data:`CLEAN_APPEARANCE`) and the subject's identity.
        """
        ident = self.identity
        if torso is None or ident is None:
            return False
        return self._like_clean_track(torso) and ident.looks_like(torso)

    def _like_clean_track(self, torso: np.ndarray) -> bool:
        """Whether a torso lies as near the track's model as a clean frame does.

        Within :data:`CLEAN_APPEARANCE` of the appearance check; never without a model.
        """
        return self._track_model is not None and \
            appearance_distance(self._track_model, torso) <= \
            CLEAN_APPEARANCE * self.options.identity.max_appearance

    def _learn_track(self, torso: np.ndarray | None) -> None:
        """Move the track's landmark-torso model towards a clean frame's.

        Only frames well within the appearance check teach it (:data:`CLEAN_APPEARANCE`),
        so that a person sliding in front cannot drag the model over frame by frame.
        """
        if torso is None:
            return
        if self._track_model is None:
            self._track_model = torso.copy()
            return
        if not self._like_clean_track(torso):
            return
        a = self.options.identity.appearance_rate
        m = (1.0 - a) * self._track_model + a * torso
        self._track_model = (m / max(float(m.sum()), 1e-12)).astype(np.float32)

    def _accept(self, frame: np.ndarray, i: int, pose: FramePose) -> None:
        """Follow a valid pose (the next ROI, the identity); drop the ROI otherwise."""
        self._roi = self.next_roi(pose) if pose.valid else None
        if self._roi is not None:
            self._last_roi = self._roi
        if pose.valid and self._roi is not None and self.detector is not None:
            roi = self._roi
            if self.identity is None:
                hist = self._fresh if self._fresh is not None else self._hist(frame, pose=pose)
                self.identity = Identity(hist, (roi.cx, roi.cy), roi.size, i,
                                         self.options.identity)
            else:
                self.identity.update(self._fresh, (roi.cx, roi.cy), roi.size, i)
        if pose.valid and self._roi is not None and self.options.focus_radius > 0 and \
                not self._crossing:
            torso = self._hist(frame, pose=pose)
            if torso is not None and self._like_clean_track(torso):
                self._learn_focus(pose, self._roi, i)
        seen = self._roi if self._roi is not None else (pose.roi if pose.valid else None)
        if seen is not None:  # where re-detection looks first (BlazePose: the mid-hip)
            self._last_seen = (seen.cx, seen.cy)
        self._fresh = None

    def step(self, frame: np.ndarray) -> FramePose:
        """Process the next frame.

        Args:
            frame: ``(H, W, 3)`` BGR uint8 frame.

        Returns:
            The :class:`FramePose` of the tracked person (``status`` says why not, if not
            valid).

        Raises:
            ShapeError: If the frame is not ``(H, W, 3)``.
        """
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ShapeError(f"frame must have shape (H, W, 3), got {frame.shape}")
        self._index += 1
        self._pose_hist = None
        i = self._index
        if self.detector is None:
            return self._step_whole_frame(frame, i)
        c = self.subject
        forced = False
        if c is not None and c.detection is not None and c.frame == i and (
                self._roi is None or not c.detection.contains((self._roi.cx, self._roi.cy))):
            self._roi, forced = self.detector.roi(c.detection, self.aspect), True
            self._fresh = c.histogram
        if self._roi is not None:
            pose = self._landmarks(frame, self._roi, forced)
            if not pose.valid and self._crossing:
                pose = self._focused(frame) or pose
            if pose.valid:
                pose = self._check(frame, i, pose)
            if not pose.valid and pose.status == NOT_FOUND:
                pose = self._search(frame, i, failed=pose)
        else:
            pose = self._search(frame, i)
        self._accept(frame, i, pose)
        return pose

    def _step_whole_frame(self, frame: np.ndarray, i: int) -> FramePose:
        """A spec without a person detector: follow the ROI, restart from the whole frame."""
        detected = self._roi is None
        roi = self.detect_roi(frame) if detected else self._roi
        assert roi is not None  # the whole frame
        pose = self._landmarks(frame, roi, detected)
        if not pose.valid and not detected:
            again = self.detect_roi(frame)
            if again is not None:
                retry = self._landmarks(frame, again, True)
                pose = retry if retry.valid or retry.score > pose.score else pose
        self._accept(frame, i, pose)
        return pose

    def nobody(self, status: str = NOT_FOUND) -> FramePose:
        """The blank :class:`FramePose` of a frame without the subject."""
        n = self.spec.landmarks.count if self.spec.landmarks is not None else \
            self.spec.num_keypoints
        nan2 = np.full((n, 2), np.nan)
        has_z = self.spec.landmarks is not None and "z" in self.spec.landmarks.fields
        world = None
        if self.spec.world is not None:
            world = np.full((n, 3), np.nan)
        return FramePose(valid=False, score=0.0, points=nan2,
                         z=np.full(n, np.nan) if has_z else None, visibility=np.zeros(n),
                         presence=np.zeros(n), world=world, roi=None, segmentation=None,
                         detected=True, status=status)
