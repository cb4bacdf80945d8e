"""--subject: parsing, the box and auto rules, the scan's tracks, the options and their checks."""

from __future__ import annotations

import numpy as np
import pytest

from torchcap.config import Config, SubjectConfig, load_config
from torchcap.detect.person import Detection
from torchcap.detect.subject import (
    SubjectOptions,
    SubjectSpec,
    choose_auto,
    choose_by_box,
    detection_torso,
    options_key,
    parse_subject,
    scan_people,
    seen_area,
    subject_options,
)
from torchcap.errors import ConfigError


def test_parse_forms():
    assert parse_subject(None).auto and parse_subject(" AUTO ").auto
    s = parse_subject("10, 20, 30, 40")
    assert s.box == (10.0, 20.0, 30.0, 40.0) and s.frame == 0 and s.text == "10,20,30,40@0"
    assert parse_subject("1.5,2,3,4@12").frame == 12


@pytest.mark.parametrize("text, match", [
    ("1,2,3", "four finite numbers"),
    ("a,b,c,d", "not understood"),
    ("1,2,3,4@x", "not understood"),
    ("1,2,0,4", "width and height must be positive"),
    ("1,2,3,4@-1", "frame must be >= 0"),
    ("1,2,inf,4", "four finite numbers"),
])
def test_parse_errors(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_subject(text)


def test_box_outside_the_image_or_past_the_clip():
    SubjectSpec((-10.0, -10.0, 20.0, 20.0)).check(100, 80, 5)  # partly inside: fine
    with pytest.raises(ConfigError, match="lies outside the 100x80 frame"):
        SubjectSpec((100.0, 0.0, 10.0, 10.0)).check(100, 80)
    with pytest.raises(ConfigError, match="lies outside"):
        SubjectSpec((-30.0, 0.0, 30.0, 10.0)).check(100, 80)
    with pytest.raises(ConfigError, match="past the clip's 5 frames; use @FRAME in 0..4"):
        SubjectSpec((0.0, 0.0, 10.0, 10.0), 5).check(100, 80, 5)


def _person(x0, y0, x1, y1, score=0.9):
    kps = np.array([[(x0 + x1) / 2, y0 + 0.7 * (y1 - y0)], [(x0 + x1) / 2, y0],
                    [(x0 + x1) / 2, y0 + 0.3 * (y1 - y0)], [(x0 + x1) / 2, y0]])
    return Detection(score, (x0, y0, x1, y1), kps, (x0, y0, x1, y1))


def test_box_takes_the_person_it_overlaps_most_and_lists_people_otherwise():
    frame = np.zeros((100, 200, 3), np.uint8)
    a, b = _person(10, 10, 60, 90), _person(100, 10, 150, 90)
    c = choose_by_box([a, b], SubjectSpec((50.0, 20.0, 70.0, 20.0)), frame)
    assert c.detection is b and c.rule == "box" and c.box == (100, 10, 50, 80)
    assert "overlapping --subject" in c.describe()
    with pytest.raises(ConfigError, match=r"overlaps nobody at frame 3; people found there "
                       r"\(x,y,w,h\): 10,10,50,80 \(score 0.90\); 100,10,50,80"):
        choose_by_box([a, b], SubjectSpec((170.0, 0.0, 10.0, 10.0), 3), frame)
    with pytest.raises(ConfigError, match="people found there .*: nobody"):
        choose_by_box([], SubjectSpec((170.0, 0.0, 10.0, 10.0)), frame)


class _Scripted:
    """A fake person detector returning scripted people per call (upright frames only)."""

    def __init__(self, script):
        self.script = list(script)

    def __call__(self, image):
        return self.script.pop(0) if self.script else []


def test_scan_links_people_and_auto_takes_the_largest_longest():
    frame = np.zeros((120, 300, 3), np.uint8)
    frame[:, :100] = (0, 0, 200)  # the big one wears red ...
    frame[:, 150:] = (200, 0, 0)  # ... the small one blue
    big = [_person(10 + 2 * k, 10, 90 + 2 * k, 110) for k in range(4)]
    small = [_person(200 - 3 * k, 40, 240 - 3 * k, 100) for k in range(4)]
    # Sample 0 searches every turn (4 calls: the people come on the first); samples 1-2
    # upright only, sample 3 every turn again.
    script = [[small[0]], [], [], [], [small[1], big[1]], [big[2], small[2]],
              [big[3], small[3]], [], [], []]
    tracks = scan_people(_Scripted(script), ((6 * k, frame) for k in range(4)),
                         SubjectOptions(scan_turn_every=3))
    assert len(tracks) == 2
    assert [f for f, _ in tracks[0].detections] == [0, 6, 12, 18]  # the small one, from 0
    assert [f for f, _ in tracks[1].detections] == [6, 12, 18]
    choice = choose_auto(tracks)
    assert choice.rule == "auto" and choice.frame == 6 and choice.detection is big[1]
    assert choice.histogram is not None and choice.candidates == 2
    assert "largest and longest seen of 2 people" in choice.describe()


def test_a_person_cut_by_the_image_border_counts_by_the_share_inside():
    whole = _person(100, 20, 140, 110)  # 40 x 90, inside a 300 x 120 frame
    assert seen_area(whole, (300, 120)) == whole.area == 3600.0
    cut = _person(-60, -40, 90, 160)  # 150 x 200 = 30000, of which 90 x 120 inside
    assert seen_area(cut, None) == cut.area == 30000.0
    assert seen_area(cut, (300, 120)) == pytest.approx(10800.0 ** 2 / 30000.0)
    assert seen_area(_person(310, 0, 400, 100), (300, 120)) == 0.0  # wholly outside
    # scanned: a passer-by close to the camera, larger but half out of the frame, in all
    # four samples; the subject whole in all four
    frame = np.zeros((120, 300, 3), np.uint8)
    frame[:, :150] = (0, 0, 200)
    frame[:, 150:] = (200, 0, 0)
    near = [_person(-120 + 5 * k, -60, 80 + 5 * k, 200) for k in range(4)]  # 200 x 260
    subject = [_person(180 + k, 20, 230 + k, 115) for k in range(4)]  # 50 x 95
    script = [[near[0], subject[0]], [], [], [], [near[1], subject[1]],
              [near[2], subject[2]], [near[3], subject[3]], [], [], []]
    tracks = scan_people(_Scripted(script), ((6 * k, frame) for k in range(4)),
                         SubjectOptions(scan_turn_every=3))
    assert len(tracks) == 2 and all(t.frame_size == (300, 120) for t in tracks)
    assert sum(d.area for _, d in tracks[0].detections) > 4 * sum(
        d.area for _, d in tracks[1].detections)
    assert choose_auto(tracks).detection is subject[0]


def test_auto_with_nobody_follows_the_first_person_found():
    c = choose_auto([])
    assert c.rule == "first" and c.detection is None and c.box is None
    assert "first person found" in c.describe()


def test_detection_torso_is_the_band_between_hip_and_shoulder():
    d = _person(0, 0, 40, 100)  # mid-hip at y=70, mid-shoulder at y=30
    q = detection_torso(d)
    assert q is not None
    assert q[:, 1].min() == pytest.approx(70 - 0.85 * 40) and q[:, 1].max() == pytest.approx(64)
    assert np.ptp(q[:, 0]) == pytest.approx(0.6 * 40)
    flat = Detection(0.9, (0, 0, 1, 1), np.zeros((4, 2)))
    assert detection_torso(flat) is None


def test_options_from_the_config_and_their_checks():
    cfg = load_config(overrides=["subject.check_every=3", "subject.max_appearance=0.6"])
    o = subject_options(cfg.subject)
    assert o.check_every == 3 and o.identity.max_appearance == 0.6
    key = options_key(o)
    assert key["check_every"] == 3 and key["reacquire_after"] == 15
    assert set(key) == {f for f in SubjectConfig.__dataclass_fields__}
    with pytest.raises(ConfigError, match="subject.scan_every must be at least 1"):
        load_config(overrides=["subject.scan_every=0"])
    with pytest.raises(ConfigError, match=r"subject.max_appearance must be in \[0, 1\]"):
        load_config(overrides=["subject.max_appearance=1.5"])
    with pytest.raises(ConfigError, match="subject.reacquire_after must be >= 0"):
        Config(subject=SubjectConfig(reacquire_after=-1)).validate()
    with pytest.raises(ConfigError, match="subject.turn_every must be a positive integer"):
        SubjectOptions(turn_every=0).check()
    assert subject_options(load_config(overrides=["subject.focus_radius=0"]).subject) \
        .focus_radius == 0.0 and key["focus_radius"] == 0.08
    with pytest.raises(ConfigError, match=r"subject.focus_radius must be in \[0, 1\]"):
        load_config(overrides=["subject.focus_radius=-0.1"])
    for bad in (1.5, True, "wide"):
        with pytest.raises(ConfigError, match=r"subject.focus_radius must be in \[0, 1\]"):
            SubjectOptions(focus_radius=bad).check()  # type: ignore[arg-type]


def test_a_person_back_after_a_gap_continues_their_track_by_colour():
    frame = np.zeros((120, 300, 3), np.uint8)
    frame[:] = (0, 0, 200)
    a0, a1, back = _person(10, 10, 60, 110), _person(12, 10, 62, 110), _person(200, 10, 250, 110)
    # Sample 0 searches every turn (4 calls), the others upright (1 call), and an empty
    # upright sample searches every turn again (4 more calls).
    script = [[a0], [], [], [], [a1]] + [[], [], [], [], []] * 4 + [[back]]
    tracks = scan_people(_Scripted(script), ((6 * k, frame) for k in range(7)),
                         SubjectOptions(scan_turn_every=100))
    assert len(tracks) == 1 and [f for f, _ in tracks[0].detections] == [0, 6, 36]
