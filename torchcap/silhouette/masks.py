"""Per-frame model masks kept as bit-packed crops, to rasterise the template once per frame.

``torchcap fit`` renders the posed template for ``overlay.mp4`` before the
silhouette stage needs the same coverage as its model mask ``M``. The overlay
hands every frame's coverage to a :class:`CroppedMasks` (the pixel box of the
projection and its bits), and :func:`~torchcap.silhouette.stage.model_masks`
reads ``M`` back instead of rasterising the mesh again.

Example:
    >>> import numpy as np
    >>> store = CroppedMasks(6, 4)
    >>> store.add((1, 1, 3, 3), np.ones((2, 2), dtype=bool))
    >>> store.add(None, None)
    >>> int(store.full(0).sum()), int(store.full(1).sum()), len(store)
    (4, 0, 2)
"""

from __future__ import annotations

import numpy as np

from torchcap.errors import ShapeError


class CroppedMasks:
    """Full-frame bool masks of one size, stored as the packed bits of a box each.

    Args:
        width: Frame width ``W``.
        height: Frame height ``H``.
    """

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = int(width), int(height)
        self._boxes: list[tuple[int, int, int, int] | None] = []
        self._bits: list[np.ndarray | None] = []

    def __len__(self) -> int:
        return len(self._boxes)

    def add(self, box: tuple[int, int, int, int] | None, crop: np.ndarray | None) -> None:
        """Append a frame: its ``box (x0, y0, x1, y1)`` (end exclusive) and mask crop.

        ``None`` (or a crop without a set pixel) appends an empty mask.

        Raises:
            ShapeError: If the crop does not fill the box or the box leaves the frame.
        """
        if box is None or crop is None or not crop.any():
            self._boxes.append(None)
            self._bits.append(None)
            return
        x0, y0, x1, y1 = (int(v) for v in box)
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise ShapeError(f"mask box {box} is not inside a {self.width}x{self.height} frame")
        if crop.shape != (y1 - y0, x1 - x0):
            raise ShapeError(f"mask crop {crop.shape} does not fill the box {box}")
        self._boxes.append((x0, y0, x1, y1))
        self._bits.append(np.packbits(np.asarray(crop, dtype=bool), axis=None))

    def full(self, i: int) -> np.ndarray:
        """Frame ``i``'s mask, bool ``(H, W)``."""
        out = np.zeros((self.height, self.width), dtype=bool)
        box, bits = self._boxes[i], self._bits[i]
        if box is None or bits is None:
            return out
        x0, y0, x1, y1 = box
        n = (y1 - y0) * (x1 - x0)
        out[y0:y1, x0:x1] = np.unpackbits(bits, count=n).astype(bool).reshape(y1 - y0, x1 - x0)
        return out
