from pathlib import Path

import numpy as np
import pytest
from detect.tiny import draw_dots

from torchcap.detect import JointDetector
from torchcap.media import VideoFrames
from torchcap.rig.joints import JOINT_INDEX
from torchcap.timing import StageTimer


def _det(spec: Path) -> JointDetector:
    return JointDetector.from_spec(spec, log=lambda _m: None)


def _hist(bgr: tuple[int, int, int]) -> np.ndarray:
    """The torso histogram of a patch of one colour (BGR)."""
    from torchcap.detect.identity import torso_histogram

    img = np.zeros((40, 40, 3), np.uint8)
    img[:] = bgr
    return torso_histogram(img, np.array([[4.0, 4.0], [35.0, 4.0], [35.0, 35.0], [4.0, 35.0]]))


def test_tracks_dots_and_marks_empty_frames(tiny_spec: Path, dot_video):
    path, centres = dot_video
    timer = StageTimer()
    res = _det(tiny_spec).run(VideoFrames(path), timer=timer)
    n = len(centres)
    assert res.num_frames == n
    empty = np.zeros(n, bool)
    empty[10:13] = True
    np.testing.assert_array_equal(res.valid, ~empty)
    # Found frames: within ~half a heatmap cell of the truth (mp4 compression blurs a bit).
    err = np.abs(res.keypoints2d[~empty, :, :2] - centres[~empty])
    assert err.max() < 3.0
    # Never garbage on empty frames.
    assert np.isnan(res.joints2d[empty]).all() and np.isnan(res.joints3d[empty]).all()
    assert (res.conf2d[empty] == 0).all() and (res.keypoints2d[empty, :, 2] == 0).all()
    assert (res.pose_score[empty] < 0.5).all() and (res.pose_score[~empty] >= 0.5).all()
    # Mapping: pelvis = blue dot, neck = mid of green and red.
    np.testing.assert_allclose(res.joints2d[~empty, JOINT_INDEX["pelvis"]],
                               res.keypoints2d[~empty, 0, :2], atol=1e-4)
    np.testing.assert_allclose(res.joints2d[~empty, JOINT_INDEX["neck"]],
                               res.keypoints2d[~empty, 1:3, :2].mean(axis=1), atol=1e-4)
    assert res.fps == 25.0 and (res.width, res.height) == (96, 96)
    for stage in ("decode", "crop", "model", "decode_output"):
        assert timer.count(stage) >= n - 3


def test_roi_follows_the_dots(tiny_spec: Path):
    det = _det(tiny_spec)
    tracker = det.tracker()
    img = draw_dots(np.zeros((200, 300, 3), np.uint8),
                    np.array([[150.0, 120.0], [140.0, 100.0], [162.0, 98.0]]), sigma=7.0)
    first = tracker.step(img)
    second = tracker.step(img)
    assert first.valid and second.valid and first.roi is not None and second.roi is not None
    assert first.roi.size == 300.0  # whole frame
    assert second.roi.size < 100.0  # keypoints' box x 2.5
    assert abs(second.roi.cx - 151.0) < 3 and abs(second.roi.cy - 109.0) < 3
    np.testing.assert_allclose(second.points, [[150.0, 120.0], [140.0, 100.0], [162.0, 98.0]],
                               atol=1.5)


def test_lost_track_recovers_on_the_same_frame(tiny_spec: Path):
    """A low score re-runs detection at once (here: the whole frame), not a frame later."""
    det = _det(tiny_spec)
    tracker = det.tracker()
    a = draw_dots(np.zeros((200, 300, 3), np.uint8),
                  np.array([[60.0, 60.0], [50.0, 40.0], [72.0, 38.0]]), sigma=7.0)
    b = draw_dots(np.zeros((200, 300, 3), np.uint8),
                  np.array([[240.0, 160.0], [230.0, 140.0], [252.0, 138.0]]), sigma=7.0)
    assert tracker.step(a).valid
    assert tracker.step(a).valid  # now tracking a small ROI at the top left
    jumped = tracker.step(b)
    assert jumped.valid and jumped.detected
    np.testing.assert_allclose(jumped.points[0], [240.0, 160.0], atol=3.0)


def test_independent_frames_batch_consistently(tiny_spec: Path, dot_video):
    path, centres = dot_video
    det = _det(tiny_spec)
    one = det.run_independent(VideoFrames(path), batch=1)
    three = det.run_independent(VideoFrames(path), batch=3)
    np.testing.assert_array_equal(one.valid, three.valid)
    np.testing.assert_allclose(one.joints2d[one.valid], three.joints2d[three.valid], atol=1e-4)
    assert one.valid.sum() == len(centres) - 3
    # Each frame on its own: the whole frame is the ROI (no person detector in this spec).
    err = np.abs(one.keypoints2d[one.valid, :, :2] - centres[one.valid])
    assert err.max() < 3.0


@pytest.mark.parametrize("theta", [0.0, 0.3, np.pi / 2, 2.9, np.pi, -np.pi / 2, -2.5])
def test_upright_turn_stands_the_body_up(theta):
    from torchcap.detect.people import turn_points
    from torchcap.detect.roi import rotation
    from torchcap.detect.tracker import upright_turn

    c = np.array([50.0, 40.0])
    head = c + rotation(theta) @ np.array([0.0, -10.0])  # the ROI's up direction
    a, b = turn_points(np.stack([c, head]), upright_turn(theta), 101, 81)
    d = b - a
    assert d[1] < 0 and abs(d[0]) <= abs(d[1])  # within 45 degrees of straight up


def test_people_seen_not_to_be_the_subject_are_remembered(tiny_spec: Path):
    from torchcap.detect.identity import Identity

    tracker = _det(tiny_spec).tracker()
    tracker.identity = Identity(_hist((0, 0, 200)), (0.0, 0.0), 10.0, 0)
    orange = _hist((0, 120, 220))  # passes the subject's (red) appearance check ...
    assert tracker.identity.looks_like(orange) and not tracker._someone_else(orange)
    tracker._remember([_hist((0, 125, 220)), None])  # ... until someone like it was rejected
    assert tracker._someone_else(orange) and not tracker._someone_else(_hist((0, 0, 200)))
    tracker._remember([_hist((k, 0, 0)) for k in range(20, 220, 20)])
    assert len(tracker._others) == 8  # the latest few


def test_a_landmark_torso_like_the_track_and_the_subject_is_trusted(tiny_spec: Path):
    """The crossing check keeps a pose whose own torso matches both the track's model (as
    closely as a clean frame) and the identity, whatever the detection near it looks like."""
    from torchcap.detect.identity import Identity

    tracker = _det(tiny_spec).tracker()
    red = _hist((0, 0, 200))
    assert not tracker._landmarks_are_subject(red)  # no identity, no track model yet
    tracker.identity = Identity(red, (0.0, 0.0), 10.0, 0)
    assert not tracker._landmarks_are_subject(red)  # no track model yet
    tracker._track_model = red.copy()
    assert tracker._landmarks_are_subject(red)
    assert tracker._landmarks_are_subject(_hist((0, 30, 200)))
    orange = _hist((0, 120, 220))  # looks like the subject, but not as closely as a clean frame
    assert tracker.identity.looks_like(orange) and not tracker._landmarks_are_subject(orange)
    assert not tracker._landmarks_are_subject(_hist((200, 0, 0))) and \
        not tracker._landmarks_are_subject(None)


def test_a_covered_subject_is_looked_for_at_the_predicted_place(tiny_spec: Path):
    """The last ROI moved to the identity's prediction; the pose there counts only if its
    torso is clearly the subject's, and only within ``reacquire_after`` frames."""
    from torchcap.detect.identity import Identity
    from torchcap.detect.roi import Roi
    from torchcap.detect.tracker import FramePose

    tracker = _det(tiny_spec).tracker()
    frame, here = np.zeros((120, 160, 3), np.uint8), np.array([100.0, 50.0])
    assert tracker._at_prediction(frame, 5, here) is None  # no identity
    red, seen = _hist((0, 0, 200)), []
    tracker.identity = Identity(red, (100.0, 50.0), 40.0, 0)
    tracker._track_model = red.copy()
    assert tracker._at_prediction(frame, 5, here) is None  # no ROI seen yet
    tracker._last_roi = Roi(10.0, 10.0, 40.0, 0.3, 1.0)
    n = 4
    pose = FramePose(valid=True, score=0.9, points=np.zeros((n, 2)), z=None,
                     visibility=np.ones(n), presence=np.ones(n), world=None, roi=None,
                     segmentation=None, detected=True)
    colours = {"torso": red}
    tracker._landmarks = lambda f, roi, detected: seen.append(roi) or pose  # type: ignore[method-assign]
    tracker._hist = lambda f, det=None, pose=None: colours["torso"]  # type: ignore[method-assign]
    assert tracker._at_prediction(frame, 5, here) is pose
    assert seen[-1] == Roi(100.0, 50.0, 40.0, 0.3, 1.0)  # the last size and turn, moved
    colours["torso"] = _hist((200, 0, 0))  # someone else's torso there
    assert tracker._at_prediction(frame, 5, here) is None
    colours["torso"] = red
    later = tracker.identity.options.reacquire_after
    assert tracker._at_prediction(frame, later, here) is None and len(seen) == 2  # gone too long
    tracker._landmarks = lambda f, roi, detected: pose.invalidated()  # type: ignore[method-assign]
    assert tracker._at_prediction(frame, 5, here) is None  # nobody the model accepts


def test_a_focused_crop_is_the_last_clean_frame_moved_on_and_greyed_about_its_skeleton(
        tiny_spec: Path):
    """The clean frames' ROI and skeleton, moved at their velocity; the radius widens with
    the frames since; the pose counts only with the subject's torso; off, without an identity
    or after ``reacquire_after`` frames it is not tried."""
    from torchcap.detect.identity import Identity
    from torchcap.detect.roi import Roi
    from torchcap.detect.subject import SubjectOptions
    from torchcap.detect.tracker import FOCUS_GROWTH, FOCUS_VELOCITY_RATE, FramePose

    tracker = _det(tiny_spec).tracker()
    frame = np.zeros((120, 160, 3), np.uint8)
    n = 4
    pose = FramePose(valid=True, score=0.9, points=np.zeros((n, 2)), z=None,
                     visibility=np.ones(n), presence=np.ones(n), world=None, roi=None,
                     segmentation=None, detected=True)
    calls: list[tuple[Roi, np.ndarray | None, float]] = []

    def landmarks(f, roi, detected, focus=None, radius=0.0):  # type: ignore[no-untyped-def]
        calls.append((roi, focus, radius))
        return pose

    tracker._landmarks = landmarks  # type: ignore[method-assign]
    red = _hist((0, 0, 200))
    colours = {"torso": red}
    tracker._hist = lambda f, det=None, pose=None: colours["torso"]  # type: ignore[method-assign]
    joints = np.tile(np.array([[50.0, 40.0]]), (16, 1))
    tracker._joints = lambda p: joints.copy()  # type: ignore[method-assign]
    assert tracker._focused(frame) is None and not calls  # nothing clean seen yet

    tracker._learn_focus(pose, Roi(50.0, 40.0, 60.0, 0.0, 1.0), 0)
    tracker._learn_focus(pose, Roi(54.0, 40.0, 60.0, 0.0, 1.0), 1)  # 4 px/frame to the right
    v = FOCUS_VELOCITY_RATE * 4.0
    np.testing.assert_allclose(tracker._focus_velocity, [v, 0.0])
    tracker._index = 6
    assert tracker._focused(frame) is None and not calls  # no identity
    tracker.identity = Identity(red, (54.0, 40.0), 60.0, 1)
    tracker._track_model = red.copy()
    assert tracker._focused(frame) is pose
    roi, focus, radius = calls[-1]
    assert roi == Roi(54.0 + 5 * v, 40.0, 60.0, 0.0, 1.0)
    assert focus is not None
    np.testing.assert_allclose(focus, joints + [5 * v, 0.0])
    r0 = tracker.options.focus_radius
    assert radius == pytest.approx(r0 * (1.0 + 5 * FOCUS_GROWTH))
    colours["torso"] = _hist((200, 0, 0))  # the pose there is someone else's
    assert tracker._focused(frame) is None
    colours["torso"] = red
    tracker._landmarks = lambda *a, **k: pose.invalidated()  # type: ignore[method-assign]
    assert tracker._focused(frame) is None  # nobody the model accepts
    tracker._landmarks = landmarks  # type: ignore[method-assign]
    tracker._index = 1 + tracker.identity.options.reacquire_after + 1
    count = len(calls)
    assert tracker._focused(frame) is None and len(calls) == count  # too long ago
    tracker._index = 6
    tracker.options = SubjectOptions(focus_radius=0.0)
    assert tracker._focused(frame) is None and len(calls) == count  # off


def test_only_clean_frames_teach_the_focus(tiny_spec: Path):
    """A frame with someone crossing, or with torso colours not clean, leaves the focus."""
    from torchcap.detect.identity import Identity

    det = _det(tiny_spec)
    tracker = det.tracker()
    img = draw_dots(np.zeros((200, 300, 3), np.uint8),
                    np.array([[150.0, 120.0], [140.0, 100.0], [162.0, 98.0]]), sigma=7.0)
    pose = tracker._landmarks(img, tracker.detect_roi(img), True)
    assert pose.valid
    red = _hist((0, 0, 200))
    tracker.identity = Identity(red, (150.0, 110.0), 60.0, 0)
    tracker._track_model = red.copy()
    colours = {"torso": red}
    tracker._hist = lambda f, det=None, pose=None: colours["torso"]  # type: ignore[method-assign]
    tracker._index = 0
    tracker._accept(img, 0, pose)
    assert tracker._focus is not None and tracker._focus[2] == 0
    k = det.spec.num_keypoints
    np.testing.assert_allclose(tracker._focus[0], det.mapping.positions(pose.points[:k]))
    tracker._crossing = True
    tracker._accept(img, 1, pose)
    assert tracker._focus[2] == 0
    tracker._crossing = False
    colours["torso"] = _hist((0, 120, 220))  # the subject, but not as clean
    tracker._accept(img, 2, pose)
    assert tracker._focus[2] == 0
    colours["torso"] = red
    tracker._accept(img, 3, pose)
    assert tracker._focus[2] == 3
    tracker._accept(img, 4, pose.invalidated())
    assert tracker._focus[2] == 3


def test_a_poses_torso_colours_are_measured_once_a_frame(tiny_spec: Path):
    from torchcap.detect.tracker import FramePose

    tracker = _det(tiny_spec).tracker()
    frame = np.zeros((80, 80, 3), np.uint8)
    frame[:] = (0, 0, 200)
    n = 4
    pose = FramePose(valid=True, score=0.9, points=np.zeros((n, 2)), z=None,
                     visibility=np.ones(n), presence=np.ones(n), world=None, roi=None,
                     segmentation=None, detected=True)
    tracker._torso = [0, 1, 2, 3]
    pose.points[:] = [[10.0, 10.0], [60.0, 10.0], [60.0, 60.0], [10.0, 60.0]]
    first = tracker._hist(frame, pose=pose)
    assert first is not None and tracker._hist(frame, pose=pose) is first
    other = FramePose(**{**pose.__dict__, "points": pose.points.copy()})
    assert tracker._hist(frame, pose=other) is not first  # another pose: measured anew
    np.testing.assert_allclose(tracker._hist(frame, pose=other), first)
    tracker.step(frame)  # a new frame forgets
    assert tracker._pose_hist is None or tracker._pose_hist[0] is not pose
