"""Mask sequences: packed ``.npz`` files and folders of mask images (torchcap.io.masks)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from torchcap.errors import InputFileError
from torchcap.io.masks import load_masks, pack_masks


def test_load_masks_from_npz_and_folder(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    masks = rng.random((3, 5, 11)) > 0.5
    np.savez(tmp_path / "m.npz", **pack_masks(masks))  # type: ignore[arg-type]
    assert (load_masks(tmp_path / "m.npz") == masks).all()
    d = tmp_path / "png"
    d.mkdir()
    for i, m in enumerate(masks):  # names sorted: 00010 after 00002
        cv2.imwrite(str(d / f"{[0, 2, 10][i]:05d}.png"), m.astype(np.uint8) * 200)
    (d / "notes.txt").write_text("ignored")
    assert (load_masks(d) == masks).all()
    colour = tmp_path / "colour"
    colour.mkdir()
    img = np.zeros((5, 11, 3), np.uint8)
    img[masks[0]] = (0, 0, 128)  # a palette-like red object
    cv2.imwrite(str(colour / "a.png"), img)
    assert (load_masks(colour)[0] == masks[0]).all()


def test_load_masks_errors(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match=r"^G .*none: no such .npz file or folder"):
        load_masks(tmp_path / "none", what="G")
    (tmp_path / "m.npy").write_bytes(b"x")
    with pytest.raises(InputFileError, match="expected an .npz of packed masks or a folder"):
        load_masks(tmp_path / "m.npy")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputFileError, match="not a readable .npz of masks"):
        load_masks(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputFileError, match="no 'masks' array"):
        load_masks(tmp_path / "other.npz")
    d = tmp_path / "sizes"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.zeros((4, 6), np.uint8))
    cv2.imwrite(str(d / "b.png"), np.zeros((5, 6), np.uint8))
    with pytest.raises(InputFileError, match="b.png is 6x5 but a.png is 6x4"):
        load_masks(d)
    e = tmp_path / "empty"
    e.mkdir()
    with pytest.raises(InputFileError, match="no mask images"):
        load_masks(e)
