"""Following the subject on real frames with the real models: turned, chosen, gone and back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import require_shared

from torchcap.detect.people import unturn_points
from torchcap.detect.subject import SubjectSpec
from torchcap.errors import ConfigError
from torchcap.media.sources import FrameSource, ImageFrames, VideoFrames

pytestmark = pytest.mark.e2e


class Frames(FrameSource):
    """Frames held in memory (a clip assembled by a test); it can look ahead."""

    def __init__(self, frames: list[np.ndarray], fps: float = 30.0) -> None:
        self.frames = frames
        self.name, self.fps, self.count = "assembled", fps, len(frames)
        self.height, self.width = frames[0].shape[:2]

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.frames)

    def preview(self, stop, step=1):  # type: ignore[no-untyped-def]
        return ((i, self.frames[i]) for i in range(0, min(stop, len(self.frames)), step))


def _jumping_jacks(n: int, scale: float = 0.5) -> list[np.ndarray]:
    path = require_shared("video", "jumping_jacks.mp4")
    src = VideoFrames(path, stop=n)
    out = [cv2.resize(f, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for f in src]
    src.close()
    return out


@pytest.mark.parametrize("turn", [180, 90])
def test_an_upside_down_or_lying_subject_is_tracked(blazepose, turn):
    frames = _jumping_jacks(30)
    h, w = frames[0].shape[:2]
    code = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180}[turn]
    upright = blazepose.run(Frames(frames))
    turned = blazepose.run(Frames([cv2.rotate(f, code) for f in frames]))
    assert turned.valid.all() and upright.valid.all()
    back = unturn_points(turned.joints2d, turn, w, h)
    err = np.linalg.norm(back - upright.joints2d, axis=-1)
    assert float(np.median(err)) < 1.0 and float(err.max()) < 8.0  # the same landmarks


def test_a_box_picks_the_dancer_at_its_frame_and_bad_boxes_say_why(blazepose, tmp_path: Path):
    davis = require_shared("davis", "dance-twirl", "JPEGImages")
    src = ImageFrames(davis, stop=12)
    res = blazepose.run(src, subject=SubjectSpec((300.0, 100.0, 200.0, 300.0), 4))
    assert res.valid.all() and res.subject_rule == "box" and res.subject_frame == 4
    x, y, bw, bh = res.subject_box
    hips = res.joints2d[4, 0]
    assert x <= hips[0] <= x + bw and y <= hips[1] <= y + bh
    with pytest.raises(ConfigError, match=r"overlaps nobody at frame 2; people found there "
                       r"\(x,y,w,h\): \d+,-?\d+,\d+,\d+ \(score 0\.\d\d\)"):
        blazepose.run(ImageFrames(davis, stop=12), subject=SubjectSpec((0.0, 0.0, 8.0, 8.0), 2))
    with pytest.raises(ConfigError, match="lies outside the 854x480 frame"):
        blazepose.run(ImageFrames(davis, stop=12),
                      subject=SubjectSpec((900.0, 0.0, 8.0, 8.0), 0))


def test_a_subject_who_leaves_and_returns_is_flagged_and_taken_back(blazepose):
    frames = _jumping_jacks(40)
    empty = np.full_like(frames[0], 90)
    clip = frames[:15] + [empty] * 20 + frames[15:40]
    res = blazepose.run(Frames(clip))
    reasons = res.reasons()
    assert res.subject_rule == "auto" and res.subject_frame == 0
    assert res.valid[:15].all() and res.valid[35:].all()
    assert not res.valid[15:35].any() and set(reasons[15:35]) == {"not_found"}
    alone = blazepose.run(Frames(frames[15:40]))
    np.testing.assert_allclose(res.joints2d[36:], alone.joints2d[1:], atol=3.0)


def _synth_clip(tmp_path: Path, **kw):  # type: ignore[no-untyped-def]
    from torchcap.rig.template import Template
    from torchcap.synth.sequence import SynthOptions, synthesize

    out = tmp_path / "clip"
    opts = {"size": (426, 240), "noise": 0.0, **kw}
    synthesize(out, options=SynthOptions(cloth="none", **opts))
    with np.load(out / "gt.npz") as z:
        gt = {k: z[k] for k in z.files}
    verts = Template.load(out / "template.npz").vertices.detach().numpy()
    height_px = float(np.ptp(verts[:, 1])) * gt["K"][0, 0] / gt["joints3d"][:, 0, 2]
    return out / "video.mp4", gt, height_px


@pytest.mark.parametrize("width", [426, 428])
def test_bystanders_crossing_never_take_the_subject(blazepose, tmp_path: Path, width: int):
    """Two people walk past, one in front: the earlier rule follows them for frames, torchcap
    flags the frames where the subject is hidden and is never on a bystander. At 428x240 the
    passer-by in front, close to the camera and cut by the image border, is the largest
    person of the opening scan; the auto rule counts what of them is inside the image."""
    from torchcap.detect.baseline import earlier_rule
    from torchcap.detect.evaluate import follow_scores

    video, gt, height = _synth_clip(tmp_path, frames=45, bystanders=2, seed=1,
                                    size=(width, 240))
    visible = gt["visible_fraction"] >= 0.5
    assert gt["visible_fraction"].min() < 0.5  # somebody does cross in front
    res = blazepose.run(VideoFrames(video))
    new = follow_scores(res.joints2d.astype(np.float64), res.valid, gt["joints2d"], height,
                        visible, gt["bystander_joints2d"])
    old_res = earlier_rule(blazepose).run(VideoFrames(video))
    old = follow_scores(old_res.joints2d.astype(np.float64), old_res.valid, gt["joints2d"],
                        height, visible, gt["bystander_joints2d"])
    assert old["on_bystander"] >= 3 and new["on_bystander"] == 0
    assert new["on_subject"] >= 0.9 and new["on_subject"] > old["on_subject"]
    reasons = res.reasons()
    assert "occluded" in set(reasons) and set(reasons[res.valid]) == {"tracked"}
    assert res.subject_rule == "auto" and res.subject_frame == 0


def test_focused_crops_keep_the_subject_through_crossings(blazepose, tmp_path: Path):
    """The benchmark's CMU walk with three bystanders (150 frames, 854x480): focused crops
    put more frames on the subject than plain crops alone, and none on a bystander."""
    from torchcap.detect.evaluate import follow_scores
    from torchcap.detect.subject import SubjectOptions

    bvh = require_shared("bvh", "cmu_131_01_walk.bvh")
    video, gt, height = _synth_clip(tmp_path, frames=150, bystanders=3, seed=0, bvh=str(bvh),
                                    size=(854, 480), noise=0.01)
    visible = gt["visible_fraction"] >= 0.5
    scores = {}
    for radius in (0.0, 0.08):
        res = blazepose.run(VideoFrames(video), subject_options=SubjectOptions(
            focus_radius=radius))
        scores[radius] = follow_scores(res.joints2d.astype(np.float64), res.valid,
                                       gt["joints2d"], height, visible,
                                       gt["bystander_joints2d"])
    assert scores[0.08]["on_bystander"] == 0 and scores[0.0]["on_bystander"] == 0
    gained = (scores[0.08]["on_subject"] - scores[0.0]["on_subject"]) * visible.sum()
    assert gained >= 3, scores


def test_a_handstand_is_tracked(blazepose, tmp_path: Path):
    from torchcap.detect.evaluate import follow_scores

    video, gt, height = _synth_clip(tmp_path, frames=30, motion="handstand", seed=2)
    res = blazepose.run(VideoFrames(video))
    s = follow_scores(res.joints2d.astype(np.float64), res.valid, gt["joints2d"], height)
    assert s["tracked"] >= 0.95 and s["on_subject"] >= 0.95
