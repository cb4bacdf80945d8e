"""The default BlazePose pipeline on real data (skipped when the models cannot be had)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from detect.tiny import write_video
from helpers import require_shared

from torchcap.cli.main import main
from torchcap.detect.evaluate import LIMB_JOINTS, axis_turns, swap_margins
from torchcap.detect.h36m import evaluate_h36m
from torchcap.media import VideoFrames

pytestmark = pytest.mark.e2e

JJ_SEGMENT = (240, 300)  # three-quarter view, a cross-fade, then a side view: the hardest part
# The clip is three shots joined by cross-fades (ghosted double images, seen frame by frame):
# inside them limbs jump from one shot's pose to the other's, so the 2D criterion skips them.
JJ_CROSS_FADES = ((78, 86), (266, 275))


def test_h36m_accuracy(blazepose):
    acc = evaluate_h36m(blazepose, require_shared("h36m"))
    assert acc.valid.all()
    assert acc.err2d.shape == (4, len(LIMB_JOINTS))
    assert acc.err2d.mean() <= 15.0  # issue 4 target, pixels over the 12 limb joints
    # 3D root-relative (metres): regression guards around the measured ~0.14 / ~0.09 m.
    assert acc.err3d_scale.mean() < 0.20
    assert acc.err3d_procrustes.mean() < 0.12
    # Depth sign: z grows away from the camera, as in the camera frame.
    assert acc.err3d_scale_zflip.mean() > acc.err3d_scale.mean() + 0.03


def test_h36m_person_detector_and_crop_batch(blazepose):
    path = require_shared("h36m", "S1", "S1_Directions_1.54138969",
                          "S1_Directions_1.54138969_000001.jpg")
    img = cv2.imread(str(path))
    dets = blazepose.person_detector(img)
    assert len(dets) == 1 and dets[0].score > 0.8
    gt = np.load(require_shared("h36m", "test_h36m_body3d.npz"))["part"][0, :, :2]
    np.testing.assert_allclose(dets[0].keypoints[0], gt[[1, 4]].mean(0), atol=25)  # mid-hip
    x0, y0, x1, y1 = dets[0].box  # BlazePose's detector boxes the face
    assert x0 < gt[10, 0] < x1 and y0 < gt[10, 1] < y1
    rx0, ry0, rx1, ry1 = dets[0].extent  # the person: all joints inside
    assert (rx0 < gt[:, 0]).all() and (gt[:, 0] < rx1).all()
    assert (ry0 < gt[:, 1]).all() and (gt[:, 1] < ry1).all()
    # A batch of crops gives the same as one at a time.
    roi = blazepose.person_detector.roi(dets[0])
    from torchcap.detect.roi import crop

    c = crop(img, roi, 256, 256)
    pair = blazepose.regressor(np.stack([c, c[:, ::-1].copy()]))
    one = blazepose.regressor(c[None])
    np.testing.assert_allclose(pair.points[0], one.points[0], atol=1e-4)


def test_jumping_jacks_tracked_without_left_right_flicker(blazepose):
    video = require_shared("video", "jumping_jacks.mp4")
    res = blazepose.run(VideoFrames(video, start=JJ_SEGMENT[0], stop=JJ_SEGMENT[1]))
    assert res.num_frames == JJ_SEGMENT[1] - JJ_SEGMENT[0]
    assert res.valid.all() and (res.pose_score > 0.5).all()
    assert (res.width, res.height) == (1920, 1080)
    # 2D: the mirrored left/right assignment is never cheaper than the kept one (frame pairs
    # t, t + 1 outside the cross-fades).
    t = np.arange(*JJ_SEGMENT)[:-1]
    inside = np.zeros(len(t), bool)
    for a, b in JJ_CROSS_FADES:
        inside |= (t + 1 >= a) & (t <= b)
    assert (~inside).sum() >= 45
    assert swap_margins(res.joints2d)[~inside].min() > 0.0
    # 3D: the hip and shoulder axes never reverse between consecutive frames.
    names = blazepose.spec.keypoints
    for a, b in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder")):
        assert axis_turns(res.world33, names.index(a), names.index(b)).max() < 90.0


def test_nobody_in_a_plain_background_video(real_models: Path, tmp_path: Path, capsys):
    rng = np.random.default_rng(0)
    frames = [np.clip(235 + rng.normal(0, 2, (360, 640, 3)), 0, 255).astype(np.uint8)
              for _ in range(6)]
    video = write_video(tmp_path / "empty_room.mp4", frames)
    out = tmp_path / "det.npz"
    rc = main(["detect", "--video", str(video), "--out", str(out), "--models-dir",
               str(real_models), "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1, cap.err
    assert "nobody was found in any of the 6 frames" in cap.err
    with np.load(out) as z:
        assert not z["valid"].any() and (z["pose_score"] == 0).all()
        assert np.isnan(z["joints2d"]).all()


def test_cli_on_real_video_with_overlay_and_segmentation(real_models: Path, tmp_path: Path,
                                                         capsys):
    video = require_shared("video", "jumping_jacks.mp4")
    frames = list(VideoFrames(video, stop=8, step=4))  # two frames, halved to keep it quick
    small = write_video(tmp_path / "clip.mp4", [cv2.resize(f, (960, 540)) for f in frames])
    out, ov = tmp_path / "det.npz", tmp_path / "ov.mp4"
    rc = main(["detect", "--video", str(small), "--out", str(out), "--overlay", str(ov),
               "--segmentation", "--person", "480,270", "--models-dir", str(real_models)])
    assert rc == 0, capsys.readouterr().err
    with np.load(out) as z:
        assert z["valid"].all() and z["segmentation"].shape == (2, 144, 256)
        assert z["segmentation"].dtype == np.uint8
        pelvis = z["joints2d"][0, 0] * 256 / 960
        assert z["segmentation"][0, int(pelvis[1]), int(pelvis[0])] > 128  # on the person
        assert z["segmentation"][0, 5, 5] < 64  # background
    assert ov.stat().st_size > 0


def test_crop_coordinates_are_mirror_symmetric(blazepose):
    """The spec's coordinate_offset: decoded positions of a mirrored crop mirror exactly.

    Crop pixel u is sampled at u / 256 and mirroring maps u to 255 - u, so a keypoint at n
    must come back at 255/256 - n. BlazePose reports x = u + 0.5 (pixels spanning
    [u, u + 1]); without the offset the sum would be 256/256.
    """
    from torchcap.detect.roi import crop

    names = blazepose.spec.keypoints
    swap = [names.index(n.replace("left", "@").replace("right", "left").replace("@", "right"))
            for n in names]
    sums = []
    for name in np.load(require_shared("h36m", "test_h36m_body3d.npz"))["imgname"]:
        img = cv2.imread(str(require_shared("h36m") / str(name)))
        pose = blazepose.detect_image(img)
        c = crop(img, pose.roi, 256, 256)
        out = blazepose.regressor(np.stack([c, c[:, ::-1]]))
        k = len(names)
        good = out.visibility[0, :k] > 0.8
        sums.append((out.points[0, :k, 0] + out.points[1, :k, 0][swap])[good].mean() * 256)
    assert abs(np.mean(sums) - 255.0) < 0.35


def _two_people() -> tuple[np.ndarray, tuple[float, float]]:
    """The jumping-jacks woman twice on the studio background: small at the left, full size at
    the right; and the small one's mid-hip. (BlazePose's detector misses a person this small in
    some layouts; it finds both in this one.)"""
    frame = next(iter(VideoFrames(require_shared("video", "jumping_jacks.mp4"))))
    strip = frame[:, 760:1160]  # the woman, mid-hip near x = 960, y = 631
    canvas = np.repeat(frame[:, :40].mean(axis=1, keepdims=True), 1920, axis=1).astype(np.uint8)
    canvas[:, 1320:1720] = strip
    small = cv2.resize(strip, None, fx=0.7, fy=0.7)
    top = 1080 - small.shape[0]
    canvas[top:, 200 : 200 + small.shape[1]] = small
    return canvas, (200 + 0.7 * 200, top + 0.7 * 631)


def test_two_people_largest_by_default_or_the_one_picked(blazepose):
    canvas, small_hip = _two_people()
    assert len(blazepose.person_detector(canvas)) == 2
    hip = blazepose.spec.keypoints.index("left_hip")
    default = blazepose.tracker()
    for _ in range(3):
        pose = default.step(canvas)
        assert pose.valid and pose.points[hip, 0] > 1320  # the larger person
    picked = blazepose.tracker(person=small_hip)
    for _ in range(3):
        pose = picked.step(canvas)
        assert pose.valid and pose.points[hip, 0] < 200 + 0.7 * 400
