"""The detection cache key: reuse on an exact match, rerun on any change."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from torchcap.detect.result import DetectionResult
from torchcap.detect.spec import default_spec_path
from torchcap.errors import InputFileError
from torchcap.fit.cache import (
    CACHE_NAME,
    KEY_NAME,
    detection_key,
    key_differences,
    load_cached,
    save_cache,
    spec_fingerprint,
)
from torchcap.fit.outdir import OutputDir, read_manifest
from torchcap.media.reader import images_fingerprint, video_fingerprint
from torchcap.media.sources import VideoFrames
from torchcap.rig.joints import JOINT_NAMES


def write_video(path: Path, frames: int = 3, size: tuple[int, int] = (64, 48),
                seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, size)
    assert vw.isOpened()
    for _ in range(frames):
        vw.write(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
    vw.release()
    return path


def tiny_result(n: int = 3, seed: int = 0) -> DetectionResult:
    rng = np.random.default_rng(seed)
    return DetectionResult(
        joints2d=rng.uniform(0, 48, (n, 16, 2)).astype(np.float32),
        conf2d=rng.uniform(0, 1, (n, 16)).astype(np.float32),
        joints3d=rng.normal(0, 0.3, (n, 16, 3)).astype(np.float32),
        joint_names=np.array(JOINT_NAMES), keypoints2d=np.zeros((n, 33, 3), np.float32),
        world33=np.zeros((n, 33, 3), np.float32), pose_score=np.ones(n, np.float32),
        valid=np.ones(n, bool), fps=30.0, width=64, height=48)


def video_key(path: Path, spec: Path | None = None) -> dict:
    frames = VideoFrames(path)
    try:
        return detection_key(video_fingerprint(path), frames.count, spec)
    finally:
        frames.close()


def test_same_video_same_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    a, b = video_key(v), video_key(v)
    assert a == b and key_differences(a, b) == []
    assert a["frames"] == 3
    assert a["source"]["path"] == str(v.resolve())
    assert a["detector_spec_sha256"] == spec_fingerprint()["sha256"]


def test_touched_video_changes_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    a = video_key(v)
    st = v.stat()
    os.utime(v, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    b = video_key(v)
    assert key_differences(a, b) == ["source.mtime_ns"]


def test_rewritten_video_changes_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4", frames=3)
    a = video_key(v)
    write_video(v, frames=5, seed=1)
    b = video_key(v)
    assert "frames" in key_differences(a, b)
    assert a != b


def test_other_path_changes_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    w = tmp_path / "copy.mp4"
    w.write_bytes(v.read_bytes())
    assert "source.path" in key_differences(video_key(v), video_key(w))


def test_other_spec_changes_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    spec = tmp_path / "spec.yaml"
    spec.write_text(default_spec_path().read_text() + "\n# edited\n")
    mapping = "blazepose_to_torchcap.yaml"
    (tmp_path / mapping).write_bytes((default_spec_path().parent / mapping).read_bytes())
    assert key_differences(video_key(v), video_key(v, spec)) == ["detector_spec_sha256"]


def test_edited_mapping_changes_key(tmp_path: Path) -> None:
    """The joint mapping named by the spec is part of the key (it changes the detections)."""
    v = write_video(tmp_path / "clip.mp4")
    spec = tmp_path / "spec.yaml"
    spec.write_text(default_spec_path().read_text())
    mapping = tmp_path / "blazepose_to_torchcap.yaml"
    mapping.write_text((default_spec_path().parent / mapping.name).read_text())
    before = video_key(v, spec)
    assert before["detector_mapping_sha256"] is not None
    mapping.write_text(mapping.read_text() + "\n# edited\n")
    assert key_differences(before, video_key(v, spec)) == ["detector_mapping_sha256"]


def test_images_key(tmp_path: Path) -> None:
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"f{i}.png"), np.full((8, 8, 3), 10 * i, np.uint8))
    (d / "notes.txt").write_text("not an image")
    a = images_fingerprint(d)
    assert [name for name, _ in a["images"]] == ["f0.png", "f1.png", "f2.png"]
    cv2.imwrite(str(d / "f3.png"), np.zeros((8, 8, 3), np.uint8))
    assert key_differences(detection_key(a, 3), detection_key(images_fingerprint(d), 4)) \
        == ["frames", "source.images"]


def test_cache_roundtrip_and_invalidation(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    out_dir = tmp_path / "out"
    key = video_key(v)
    assert load_cached(out_dir, key)[0] is None
    result = tiny_result()
    save_cache(OutputDir.open(out_dir), result, key)
    assert {CACHE_NAME, KEY_NAME} <= read_manifest(out_dir)
    cached, reason = load_cached(out_dir, key)
    assert cached is not None and reason == "the key matches"
    np.testing.assert_array_equal(cached.joints2d, result.joints2d)
    # A changed input: rerun.
    other = dict(key, frames=4)
    cached, reason = load_cached(out_dir, other)
    assert cached is None and "frames" in reason
    # A modified cache file: rerun.
    data = (out_dir / CACHE_NAME).read_bytes()
    (out_dir / CACHE_NAME).write_bytes(data + b"x")
    cached, reason = load_cached(out_dir, key)
    assert cached is None and "modified" in reason
    # A missing or broken key file: rerun.
    (out_dir / CACHE_NAME).write_bytes(data)
    assert load_cached(out_dir, key)[0] is not None
    (out_dir / KEY_NAME).write_text("{")
    assert load_cached(out_dir, key)[0] is None


def test_resave_replaces_key(tmp_path: Path) -> None:
    v = write_video(tmp_path / "clip.mp4")
    out_dir = tmp_path / "out"
    key = video_key(v)
    save_cache(OutputDir.open(out_dir), tiny_result(seed=0), key)
    new = dict(key, frames=99)
    save_cache(OutputDir.open(out_dir), tiny_result(seed=1), new)
    assert load_cached(out_dir, key)[0] is None
    cached = load_cached(out_dir, new)[0]
    assert cached is not None
    np.testing.assert_array_equal(cached.joints2d, tiny_result(seed=1).joints2d)


def test_missing_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such video"):
        video_fingerprint(tmp_path / "none.mp4")
    with pytest.raises(InputFileError, match="no such detector spec"):
        spec_fingerprint(tmp_path / "none.yaml")
