import json

import cv2
import numpy as np
import pytest
import torch

from torchcap import Camera
from torchcap.errors import InputFileError, ShapeError


def points(n=40):
    g = torch.Generator().manual_seed(3)
    xyz = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1
    xyz[:, 2] = xyz[:, 2].abs() * 3 + 1.0
    return xyz


def test_project_matches_opencv():
    cam = Camera(800.0, 780.0, 320.2, 241.7, 640, 480)
    xyz = points()
    ref, _ = cv2.projectPoints(xyz.numpy(), np.zeros(3), np.zeros(3), cam.K.double().numpy(), None)
    got = cam.project(xyz)
    np.testing.assert_allclose(got.numpy(), ref[:, 0], atol=1e-4)


def test_project_with_distortion_matches_opencv():
    dist = (-0.2, 0.05, 0.001, -0.002, 0.01)
    cam = Camera(800.0, 800.0, 320.0, 240.0, 640, 480, distortion=dist)
    xyz = points()
    ref, _ = cv2.projectPoints(
        xyz.numpy(), np.zeros(3), np.zeros(3), cam.K.double().numpy(), np.array(dist)
    )
    np.testing.assert_allclose(cam.project(xyz).numpy(), ref[:, 0], atol=1e-3)
    back = cam.unproject(cam.project(xyz), xyz[:, 2])
    np.testing.assert_allclose(back.numpy(), xyz.numpy(), atol=1e-4)


def test_pixel_centre_convention():
    cam = Camera.from_fov(640, 480, 60.0)
    assert cam.project(torch.tensor([0.0, 0.0, 1.0])).tolist() == [319.5, 239.5]
    # the right border of the image (u = W - 0.5) sits at half the field of view
    edge = cam.project(torch.tensor([np.tan(np.radians(30.0)), 0.0, 1.0]))
    assert abs(float(edge[0]) - 639.5) < 1e-4
    assert abs(cam.fov_deg - 60.0) < 1e-4  # K is stored in float32


def test_unproject_roundtrip_and_shapes():
    cam = Camera.from_fov(320, 240, 50.0)
    xyz = points().reshape(4, 10, 3).float()
    uv = cam.project(xyz)
    assert uv.shape == (4, 10, 2)
    torch.testing.assert_close(cam.unproject(uv, xyz[..., 2]), xyz, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(cam.unproject(uv, xyz[..., 2:]), xyz, atol=1e-5, rtol=1e-5)


def test_project_gradcheck():
    cam = Camera(500.0, 510.0, 100.0, 90.0, 200, 180).double()
    xyz = points(5).requires_grad_(True)
    assert torch.autograd.gradcheck(cam.project, (xyz,))


def test_k_and_file_roundtrip(tmp_path):
    cam = Camera(500.0, 510.0, 100.0, 90.0, 200, 180, distortion=(0.1, 0, 0, 0, 0))
    assert cam.K.shape == (3, 3)
    path = tmp_path / "cam.json"
    cam.save(path)
    back = Camera.from_file(path)
    torch.testing.assert_close(back.K, cam.K)
    torch.testing.assert_close(back.distortion, cam.distortion)
    (tmp_path / "k.json").write_text(json.dumps({"K": cam.K.tolist(), "width": 200, "height": 180}))
    torch.testing.assert_close(Camera.from_file(tmp_path / "k.json").K, cam.K)


def test_bad_inputs(tmp_path):
    with pytest.raises(InputFileError, match="not found"):
        Camera.from_file(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputFileError, match="cannot read camera JSON"):
        Camera.from_file(tmp_path / "bad.json")
    (tmp_path / "lack.json").write_text(json.dumps({"fx": 1, "fy": 1, "cx": 0, "cy": 0}))
    with pytest.raises(InputFileError, match="lacks key 'width'"):
        Camera.from_file(tmp_path / "lack.json")
    (tmp_path / "neg.json").write_text(
        json.dumps({"fx": -1, "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4})
    )
    with pytest.raises(InputFileError, match="focal lengths must be positive"):
        Camera.from_file(tmp_path / "neg.json")
    with pytest.raises(ShapeError, match="fov_deg"):
        Camera.from_fov(640, 480, 200.0)
    with pytest.raises(ShapeError, match="width and height"):
        Camera(1.0, 1.0, 0.0, 0.0, 0, 10)
    cam = Camera.from_fov(64, 48, 60.0)
    with pytest.raises(ShapeError, match=r"points must have shape \(\.\.\., 3\)"):
        cam.project(torch.zeros(5, 2))
    with pytest.raises(ShapeError, match="depth must have shape"):
        cam.unproject(torch.zeros(5, 2), torch.zeros(4))


def test_device_dtype(device, dtype):
    cam = Camera.from_fov(64, 48, 60.0).to(device)
    uv = cam.project(torch.tensor([[0.1, 0.2, 2.0]], device=device, dtype=dtype))
    assert uv.device.type == device.type and uv.dtype == dtype


def test_crop_moves_the_principal_point_and_keeps_distortion():
    cam = Camera(500.0, 510.0, 320.0, 240.0, 640, 480, distortion=[0.1, 0.0, 0.0, 0.0, 0.0])
    sub = cam.crop((100, 50, 300, 250))
    assert (sub.width, sub.height) == (200, 200) and sub.has_distortion
    pts = torch.tensor([[0.1, -0.2, 2.0], [0.3, 0.1, 3.0]], dtype=torch.float64)
    full = cam.double().project(pts)
    torch.testing.assert_close(sub.double().project(pts), full - torch.tensor([100.0, 50.0],
                                                                              dtype=torch.float64))
    with pytest.raises(ShapeError, match="crop box"):
        cam.crop((10, 10, 10, 20))
