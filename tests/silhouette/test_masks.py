"""CroppedMasks: packed crops back to full frames, empty entries, bad boxes."""

from __future__ import annotations

import numpy as np
import pytest

from torchcap.errors import ShapeError
from torchcap.silhouette.masks import CroppedMasks


def test_round_trip_of_random_crops() -> None:
    rng = np.random.default_rng(0)
    store = CroppedMasks(37, 23)
    expected = []
    for _ in range(6):
        x0, y0 = int(rng.integers(0, 30)), int(rng.integers(0, 18))
        x1, y1 = int(rng.integers(x0 + 1, 38)), int(rng.integers(y0 + 1, 24))
        crop = rng.random((y1 - y0, x1 - x0)) > 0.5
        crop[0, 0] = True
        store.add((x0, y0, x1, y1), crop)
        full = np.zeros((23, 37), dtype=bool)
        full[y0:y1, x0:x1] = crop
        expected.append(full)
    store.add(None, None)
    store.add((0, 0, 2, 2), np.zeros((2, 2), dtype=bool))  # nothing set: stored as empty
    assert len(store) == 8
    for i, full in enumerate(expected):
        np.testing.assert_array_equal(store.full(i), full)
    assert store.full(6).shape == (23, 37) and not store.full(6).any()
    assert not store.full(7).any()


def test_bad_boxes() -> None:
    store = CroppedMasks(10, 8)
    with pytest.raises(ShapeError, match="not inside a 10x8 frame"):
        store.add((5, 0, 11, 4), np.ones((4, 6), dtype=bool))
    with pytest.raises(ShapeError, match="does not fill the box"):
        store.add((0, 0, 4, 4), np.ones((3, 4), dtype=bool))
    assert len(store) == 0
