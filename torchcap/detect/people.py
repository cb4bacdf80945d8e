"""Finding people in any orientation: the person detector run on turned copies of a frame.

BlazePose's person detector keys on the face and misses people upside down or
lying. :func:`find_people` runs it on the frame turned by multiples of 90
degrees (exact pixel permutations, ``cv2.rotate``), maps each detection's box
and keypoints back to the frame, and merges the people found at several turns.
The keypoints carry the orientation: the landmark ROI built from them
(:meth:`~torchcap.detect.person.PersonDetector.roi`) is turned with the person,
so the landmark model sees them upright.

Turning the frame by ``k`` quarter turns clockwise maps pixel ``(x, y)`` of a
``W x H`` frame to (pixel centres at integers, docs/conventions.md):

==========  ======================  =====================
turn (deg)  turned pixel            turned size
==========  ======================  =====================
0           ``(x, y)``              ``W x H``
90          ``(H - 1 - y, x)``      ``H x W``
180         ``(W - 1 - x, H - 1 - y)``  ``W x H``
270         ``(y, W - 1 - x)``      ``H x W``
==========  ======================  =====================

Example:
    >>> import numpy as np
    >>> p = np.array([[10.0, 2.0]])
    >>> turned = turn_points(p, 90, 40, 30)
    >>> turned.tolist(), unturn_points(turned, 90, 40, 30).tolist()
    ([[27.0, 10.0]], [[10.0, 2.0]])
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from torchcap.detect.person import Detection, PersonDetector
from torchcap.detect.ssd import box_iou
from torchcap.errors import ConfigError

TURNS = (0, 90, 180, 270)
"""The turns (degrees clockwise) :func:`find_people` may try."""

MERGE_IOU = 0.4
"""People found at two turns whose extents overlap by more than this are one person."""

_CV2_TURN = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180,
             270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def _check_turn(turn: int) -> None:
    if turn not in TURNS:
        raise ConfigError(f"turn {turn!r} is not one of {', '.join(map(str, TURNS))} degrees")


def turn_image(image: np.ndarray, turn: int) -> np.ndarray:
    """``image`` turned ``turn`` degrees clockwise (a multiple of 90)."""
    _check_turn(turn)
    return image if turn == 0 else cv2.rotate(image, _CV2_TURN[turn])


def turn_points(points: np.ndarray, turn: int, width: int, height: int) -> np.ndarray:
    """Frame pixels ``(..., 2)`` to pixels of the frame turned ``turn`` degrees clockwise.

    Args:
        points: ``(..., 2)`` pixels of the ``width x height`` frame.
        turn: 0, 90, 180 or 270.
        width: Frame width.
        height: Frame height.

    Returns:
        ``(..., 2)`` pixels of the turned frame.
    """
    _check_turn(turn)
    p = np.asarray(points, dtype=np.float64)
    x, y = p[..., 0], p[..., 1]
    if turn == 0:
        out = (x, y)
    elif turn == 90:
        out = (height - 1 - y, x)
    elif turn == 180:
        out = (width - 1 - x, height - 1 - y)
    else:
        out = (y, width - 1 - x)
    return np.stack(out, axis=-1)


def unturn_points(points: np.ndarray, turn: int, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`turn_points`: turned-frame pixels back to the ``width x height`` frame."""
    _check_turn(turn)
    p = np.asarray(points, dtype=np.float64)
    u, v = p[..., 0], p[..., 1]
    if turn == 0:
        out = (u, v)
    elif turn == 90:
        out = (v, height - 1 - u)
    elif turn == 180:
        out = (width - 1 - u, height - 1 - v)
    else:
        out = (width - 1 - v, u)
    return np.stack(out, axis=-1)


def _unturn(det: Detection, detector: PersonDetector, turn: int, width: int,
            height: int) -> Detection:
    x0, y0, x1, y1 = det.box
    corners = unturn_points(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), turn, width,
                            height)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    kps = unturn_points(det.keypoints, turn, width, height)
    region = detector.roi(Detection(det.score, det.box, kps), 1.0).box()
    return Detection(det.score, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])), kps,
                     region, turn=turn)


def merge_people(found: Sequence[Detection], iou: float = MERGE_IOU) -> list[Detection]:
    """One detection per person: of those whose extents overlap by more than ``iou``, one.

    An upright detection is kept over a turned one of the same person (turned
    searches exist for people the upright detector misses), else the best score.

    Args:
        found: Detections from one or several turns of the same frame.
        iou: Overlap threshold of the extents.

    Returns:
        The kept detections, upright first, then by score.
    """
    order = sorted(found, key=lambda d: (d.turn != 0, -d.score))
    kept: list[Detection] = []
    for d in order:
        if kept:
            over = box_iou(np.array(d.extent), np.array([k.extent for k in kept]))
            if float(over.max()) > iou:
                continue
        kept.append(d)
    return kept


def find_people(detector: PersonDetector, frame: np.ndarray,
                turns: Sequence[int] = (0,)) -> list[Detection]:
    """Everybody the detector finds in ``frame`` at the given turns, in frame pixels.

    Args:
        detector: The person detector.
        frame: ``(H, W, 3)`` BGR uint8 frame.
        turns: Turns to try, degrees clockwise (each costs one detector run).

    Returns:
        One :class:`~torchcap.detect.person.Detection` per person (merged across turns,
        best score first); each records the ``turn`` it was found at.
    """
    h, w = frame.shape[:2]
    found: list[Detection] = []
    for turn in turns:
        dets = detector(turn_image(frame, turn))
        if turn == 0:
            found.extend(dets)
        else:
            found.extend(_unturn(d, detector, turn, w, h) for d in dets)
    return merge_people(found) if len(turns) > 1 else found


def describe(people: Sequence[Detection]) -> str:
    """``"(x, y, w, h) score s; ..."`` of each person's extent, for messages."""
    if not people:
        return "nobody"
    parts = []
    for d in people:
        x0, y0, x1, y1 = d.extent
        turned = f", turned {d.turn} deg" if d.turn else ""
        parts.append(f"{x0:.0f},{y0:.0f},{x1 - x0:.0f},{y1 - y0:.0f} (score {d.score:.2f}"
                     f"{turned})")
    return "; ".join(parts)

