"""The template build's hand strokes: wrists to knuckles from BlazePose's own hand landmarks."""

from __future__ import annotations

import numpy as np

from torchcap.scan.build import HAND_LANDMARKS, hand_mask


def _keypoints() -> np.ndarray:
    kp = np.zeros((33, 3))
    kp[:, 2] = 0.9
    kp[15, :2] = (20, 30)  # left wrist, its knuckles 10 px further out
    for k in (17, 19, 21):
        kp[k, :2] = (30, 30)
    kp[16, :2] = (60, 30)  # right wrist
    for k in (18, 20, 22):
        kp[k, :2] = (50, 30)
    return kp


def test_strokes_join_each_wrist_to_its_knuckles() -> None:
    assert HAND_LANDMARKS == ((15, (17, 19, 21)), (16, (18, 20, 22)))
    m = hand_mask(_keypoints(), (48, 80), 3)
    assert m.dtype == np.bool_ and m.shape == (48, 80)
    assert m[30, 20:31].all() and m[30, 50:61].all()  # both palms
    assert not m[30, 35:45].any() and not m[:25].any()  # nothing between the hands


def test_unseen_landmarks_and_other_layouts_draw_nothing() -> None:
    kp = _keypoints()
    kp[16, 2] = 0.1  # the right wrist unseen: no right hand
    kp[17, 2] = kp[19, 2] = kp[21, 2] = 0.2  # and no left knuckle seen
    assert not hand_mask(kp, (48, 80), 3).any()
    kp = _keypoints()
    kp[19, :2] = np.nan
    m = hand_mask(kp, (48, 80), 3)
    assert m[30, 20:31].all()  # the other two knuckles still draw the left palm
    assert not hand_mask(np.zeros((17, 3)), (48, 80), 3).any()  # not BlazePose's 33
    assert not hand_mask(None, (48, 80), 3).any()
