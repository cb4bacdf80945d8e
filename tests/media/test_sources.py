from pathlib import Path

import cv2
import numpy as np
import pytest
from detect.tiny import write_video

from torchcap.errors import InputFileError
from torchcap.media.sources import ImageFrames, VideoFrames, prefetch, timed
from torchcap.timing import StageTimer


def _frames(n: int, h: int = 32, w: int = 48) -> list[np.ndarray]:
    out = []
    for i in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[:, : (i * 4) % w + 1] = 200
        out.append(f)
    return out


def test_video_frames_stream(tmp_path: Path):
    path = write_video(tmp_path / "v.mp4", _frames(7))
    src = VideoFrames(path)
    assert (src.width, src.height, src.count) == (48, 32, 7) and src.fps == 25.0
    got = list(src)
    assert len(got) == 7 and got[0].shape == (32, 48, 3) and got[0].dtype == np.uint8
    sub = list(VideoFrames(path, start=2, stop=7, step=2))
    assert len(sub) == 3
    np.testing.assert_array_equal(sub[0], got[2])


def test_prefetch_matches_plain_iteration(tmp_path: Path):
    path = write_video(tmp_path / "v.mp4", _frames(9))
    plain = list(VideoFrames(path))
    timer = StageTimer()
    fetched = list(prefetch(VideoFrames(path), timer, depth=2))
    assert len(fetched) == 9 and timer.count("decode") == 9
    for a, b in zip(plain, fetched, strict=True):
        np.testing.assert_array_equal(a, b)
    t2 = StageTimer()
    assert len(list(timed(VideoFrames(path), t2))) == 9 and t2.count("decode") == 9


def test_prefetch_stops_early_and_reraises(tmp_path: Path):
    path = write_video(tmp_path / "v.mp4", _frames(20))
    it = prefetch(VideoFrames(path), depth=2)
    next(it)
    it.close()  # consumer stops early: the decoder thread ends
    src = ImageFrames(_image_dir(tmp_path / "imgs", 3))
    cv2.imwrite(str(tmp_path / "imgs" / "zzz_small.png"), np.zeros((4, 4, 3), np.uint8))
    src.files.append(tmp_path / "imgs" / "zzz_small.png")
    with pytest.raises(InputFileError, match="frames need one size"):
        list(prefetch(src))


def test_unreadable_images_are_skipped_and_listed(tmp_path: Path):
    d = _image_dir(tmp_path / "imgs", 4)  # frame0, frame5, frame10, frame15
    (d / "frame5.png").write_bytes(b"not a png")
    (d / "frame7.jpg").write_bytes(b"")
    src = ImageFrames(d)
    assert src.count == 5  # five image files
    frames = list(src)
    assert len(frames) == 3
    assert [f.name for f in src.unreadable] == ["frame5.png", "frame7.jpg"]
    ref = _frames(4)
    for got, want in zip(frames, [ref[0], ref[2], ref[3]], strict=True):
        np.testing.assert_array_equal(got, want)
    # the look-ahead numbers frames as the main pass does (frame10.png is frame 1)
    ahead = ImageFrames(d).preview(3, 1)
    assert ahead is not None
    got = [(i, f) for i, f in ahead]
    assert [i for i, _ in got] == [0, 1, 2]
    np.testing.assert_array_equal(got[1][1], ref[2])
    stepped = ImageFrames(d).preview(3, 2)
    assert stepped is not None and [i for i, _ in stepped] == [0, 2]


def test_a_folder_whose_first_images_are_all_unreadable_is_refused(tmp_path: Path):
    d = tmp_path / "bad"
    d.mkdir()
    for i in range(3):
        (d / f"{i}.png").write_bytes(b"garbage")
    with pytest.raises(InputFileError, match="none of the first 3 images can be read"):
        ImageFrames(d)


def _image_dir(d: Path, n: int) -> Path:
    d.mkdir()
    for i, f in enumerate(_frames(n)):
        cv2.imwrite(str(d / f"frame{i * 5}.png"), f)  # frame0, frame5, frame10: natural order
    return d


def test_image_frames_sorted_by_name_with_numbers(tmp_path: Path):
    d = _image_dir(tmp_path / "imgs", 3)
    (d / "notes.txt").write_text("not an image")
    src = ImageFrames(d, fps=12.0)
    assert [f.name for f in src.files] == ["frame0.png", "frame5.png", "frame10.png"]
    assert (src.width, src.height, src.count, src.fps) == (48, 32, 3, 12.0)
    assert len(list(src)) == 3


def test_image_of_another_size(tmp_path: Path):
    d = _image_dir(tmp_path / "imgs", 2)
    cv2.imwrite(str(d / "frame99.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputFileError, match="frames need one size"):
        list(ImageFrames(d))


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.mp4", "no such video file"),
        (lambda p: p, "is a folder; pass a folder of images with --images"),
        (lambda p: (p / "notes.mp4").write_text("hello") and p / "notes.mp4", "not a video"),
    ],
)
def test_bad_videos(tmp_path: Path, make, match):
    with pytest.raises(InputFileError, match=match):
        VideoFrames(make(tmp_path))


def test_zero_frame_video(tmp_path: Path):
    path = tmp_path / "empty.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 25.0, (48, 32))
    vw.release()
    assert path.exists()
    with pytest.raises(InputFileError, match="no decodable frames|has no frames"):
        VideoFrames(path)


def test_bad_image_folders(tmp_path: Path):
    with pytest.raises(InputFileError, match="no such folder"):
        ImageFrames(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="no images"):
        ImageFrames(tmp_path / "empty")
    (tmp_path / "file.png").write_bytes(b"x")
    with pytest.raises(InputFileError, match="not a folder"):
        ImageFrames(tmp_path / "file.png")


def test_preview_reads_ahead_without_disturbing_the_pass(tmp_path: Path):
    path = write_video(tmp_path / "v.mp4", _frames(9))
    src = VideoFrames(path)
    plain = list(VideoFrames(path))
    ahead = src.preview(7, 3)
    assert ahead is not None
    got = list(ahead)
    assert [i for i, _ in got] == [0, 3, 6]
    for i, f in got:
        np.testing.assert_array_equal(f, plain[i])
    assert len(list(src)) == 9  # the main pass is whole
    sub = VideoFrames(path, start=1, step=2)  # indices count the source's own frames
    sub_ahead = sub.preview(3)
    assert sub_ahead is not None
    np.testing.assert_array_equal(next(iter(sub_ahead))[1], plain[1])


def test_image_preview_and_the_base_class(tmp_path: Path):
    for i, f in enumerate(_frames(5)):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), f)
    src = ImageFrames(tmp_path)
    ahead = src.preview(10, 2)
    assert ahead is not None and [i for i, _ in ahead] == [0, 2, 4]

    class Plain(VideoFrames.__mro__[1]):  # FrameSource: cannot look ahead
        pass

    assert Plain().preview(3) is None
