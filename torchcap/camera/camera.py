"""Pinhole camera with optional Brown-Conrady distortion, projecting through kornia.

Conventions (docs/conventions.md): camera frame ``x`` right, ``y`` down, ``z``
forward, metres. Pixel coordinates follow OpenCV: the centre of the top-left
pixel is ``(0, 0)`` and pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5]``, so the
image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` and its centre is
``((W - 1) / 2, (H - 1) / 2)``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import torch
from kornia.geometry.calibration import distort_points, undistort_points
from kornia.geometry.camera.perspective import project_points, unproject_points
from torch import nn

from torchcap._checks import check_last_dims
from torchcap.atomic import atomic_write_text
from torchcap.errors import InputFileError, ShapeError

DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")


class Camera(nn.Module):
    """A pinhole camera (buffers only).

    Args:
        fx: Focal length along x, pixels.
        fy: Focal length along y, pixels.
        cx: Principal point x, pixels (OpenCV pixel-centre convention).
        cy: Principal point y, pixels.
        width: Image width, pixels.
        height: Image height, pixels.
        distortion: Optional OpenCV coefficients ``(k1, k2, p1, p2, k3)``; ``None``
            or all zeros means an ideal pinhole.

    Example:
        >>> import torch
        >>> cam = Camera.from_fov(640, 480, 60.0)
        >>> cam.project(torch.tensor([0.0, 0.0, 2.0])).tolist()
        [319.5, 239.5]
    """

    K: torch.Tensor
    distortion: torch.Tensor

    def __init__(
        self,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        width: int,
        height: int,
        distortion: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        values = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
        for key, value in values.items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ShapeError(f"camera {key} must be a finite number, got {value!r}")
        if fx <= 0 or fy <= 0:
            raise ShapeError(f"camera focal lengths must be positive, got fx={fx}, fy={fy}")
        if int(width) <= 0 or int(height) <= 0 or int(width) != width or int(height) != height:
            raise ShapeError(
                f"camera width and height must be positive integers, got {width}x{height}"
            )
        dist = [0.0] * 5 if distortion is None else [float(d) for d in distortion]
        if len(dist) != 5 or not all(math.isfinite(d) for d in dist):
            raise ShapeError(
                f"distortion must be 5 finite numbers {DISTORTION_KEYS}, got {distortion!r}"
            )
        self.width = int(width)
        self.height = int(height)
        k = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
        self.register_buffer("K", k.to(torch.get_default_dtype()))
        self.register_buffer("distortion", torch.tensor(dist, dtype=torch.get_default_dtype()))

    # --------------------------------------------------------------- builders
    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> Camera:
        """A camera with square pixels, centred principal point and horizontal field of view.

        Args:
            width: Image width, pixels.
            height: Image height, pixels.
            fov_deg: Horizontal field of view in degrees, in ``(0, 180)``.

        Returns:
            A new :class:`Camera` with ``fx = fy = width / (2 tan(fov / 2))`` and
            ``(cx, cy) = ((width - 1) / 2, (height - 1) / 2)``.
        """
        if not (isinstance(fov_deg, (int, float)) and 0.0 < fov_deg < 180.0):
            raise ShapeError(f"fov_deg must be in (0, 180) degrees, got {fov_deg!r}")
        f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> Camera:
        """Read a camera JSON file.

        Accepted keys: ``width``, ``height`` and either ``fx, fy, cx, cy`` or a
        3x3 ``K``; optional ``distortion`` (5 numbers, OpenCV order).

        Raises:
            InputFileError: If the file is missing, is not JSON, or lacks keys.
        """
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputFileError(
                f"{p}: camera file not found; check the --intrinsics path"
            ) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputFileError(f"{p}: cannot read camera JSON ({exc})") from None
        if not isinstance(data, dict):
            raise InputFileError(
                f"{p}: camera JSON must be an object with fx, fy, cx, cy, width, height"
            )
        try:
            if "K" in data:
                k = data["K"]
                fx, fy, cx, cy = float(k[0][0]), float(k[1][1]), float(k[0][2]), float(k[1][2])
            else:
                fx, fy, cx, cy = (float(data[key]) for key in ("fx", "fy", "cx", "cy"))
            width, height = int(data["width"]), int(data["height"])
        except KeyError as exc:
            raise InputFileError(
                f"{p}: camera JSON lacks key {exc}; need width, height and fx, fy, cx, cy (or K)"
            ) from None
        except (TypeError, ValueError, IndexError) as exc:
            raise InputFileError(f"{p}: bad camera value ({exc})") from None
        try:
            return cls(fx, fy, cx, cy, width, height, distortion=data.get("distortion"))
        except ShapeError as exc:
            raise InputFileError(f"{p}: {exc}") from None

    def to_dict(self) -> dict[str, object]:
        """JSON-serialisable description, readable by :meth:`from_file`."""
        k = self.K.detach().cpu().double()
        out: dict[str, object] = {
            "fx": float(k[0, 0]),
            "fy": float(k[1, 1]),
            "cx": float(k[0, 2]),
            "cy": float(k[1, 2]),
            "width": self.width,
            "height": self.height,
        }
        if self.has_distortion:
            out["distortion"] = [float(d) for d in self.distortion.cpu()]
        return out

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the camera JSON atomically."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def crop(self, box: tuple[int, int, int, int]) -> Camera:
        """The camera of the pixels ``box = (x0, y0, x1, y1)`` (end exclusive) of this image.

        Same focal lengths and distortion; the principal point moves by ``(-x0, -y0)``,
        so a point projects to its pixel in the full image minus ``(x0, y0)``.

        Raises:
            ShapeError: If the box is empty.

        Example:
            >>> cam = Camera.from_fov(640, 480, 60.0).crop((100, 50, 300, 250))
            >>> (cam.width, cam.height), round(float(cam.K[0, 2]), 1)
            ((200, 200), 219.5)
        """
        x0, y0, x1, y1 = (int(v) for v in box)
        if x1 <= x0 or y1 <= y0:
            raise ShapeError(f"camera crop box {box} is empty; give (x0, y0, x1, y1), x1 > x0")
        k = self.K.detach().double().cpu()
        dist = [float(d) for d in self.distortion.cpu()] if self.has_distortion else None
        return Camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]) - x0, float(k[1, 2]) - y0,
                      x1 - x0, y1 - y0, distortion=dist)

    # ---------------------------------------------------------------- queries
    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return bool((self.distortion != 0).any())

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view in degrees."""
        return math.degrees(2.0 * math.atan(self.width / (2.0 * float(self.K[0, 0]))))

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Project camera-frame points to pixels (kornia ``project_points``).

        Args:
            points: Points, shape ``(..., 3)``, with ``z > 0``.

        Returns:
            Pixel coordinates ``(u, v)``, shape ``(..., 2)``.
        """
        check_last_dims(points, (3,), "points")
        k = self.K.to(points)
        flat = project_points(points.reshape(-1, 3), k)  # kornia wants (N, 3)
        if self.has_distortion:
            flat = distort_points(flat[None], k[None], self.distortion.to(points)[None])[0]
        return flat.reshape(*points.shape[:-1], 2)

    def unproject(self, pixels: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Back-project pixels at given depths (kornia ``unproject_points``).

        Args:
            pixels: Pixel coordinates, shape ``(..., 2)``.
            depth: Depth ``z`` in metres, shape ``(...)`` or ``(..., 1)``.

        Returns:
            Camera-frame points, shape ``(..., 3)``.
        """
        check_last_dims(pixels, (2,), "pixels")
        if depth.shape == pixels.shape[:-1]:
            depth = depth[..., None]
        if depth.shape != (*pixels.shape[:-1], 1):
            raise ShapeError(
                f"depth must have shape {tuple(pixels.shape[:-1])} or {(*pixels.shape[:-1], 1)}, "
                f"got {tuple(depth.shape)}"
            )
        k = self.K.to(pixels)
        flat = pixels.reshape(-1, 2)
        if self.has_distortion:
            flat = undistort_points(
                flat[None], k[None], self.distortion.to(pixels)[None], num_iters=20
            )[0]
        points = unproject_points(flat, depth.reshape(-1, 1).to(pixels), k, normalize=False)
        return points.reshape(*pixels.shape[:-1], 3)

    def extra_repr(self) -> str:
        """Summary for ``print(camera)``."""
        k = self.K
        return (
            f"fx={float(k[0, 0]):.2f}, fy={float(k[1, 1]):.2f}, cx={float(k[0, 2]):.2f}, "
            f"cy={float(k[1, 2]):.2f}, size={self.width}x{self.height}"
        )
