"""Video and image-folder sources, and open_sequence's dispatch."""
from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.sources import video as video_module
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.sources.images import ImageFolderSource, natural_key
from keyshot_torch.sources.open import FrameSource, open_sequence
from keyshot_torch.sources.video import VideoSource

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
COCKATOO = DATA / "video" / "cockatoo_handheld.mp4"
MICRO = DATA / "euroc_micro_V1_01"
needs_video = pytest.mark.skipif(not COCKATOO.is_file(), reason=f"real video absent: {COCKATOO}")


def write_video(path: Path, n: int = 10, fps: float = 25.0, size=(64, 48)) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[..., 2] = 20 * i  # red in BGR
        writer.write(frame)
    writer.release()


# ------------------------------------------------------------------------------------------- video

@needs_video
def test_real_video_properties_and_frames():
    source = VideoSource(COCKATOO, resize=(320, 180))
    assert source.fps == 20.0 and source.frame_count == len(source) == 280
    assert source.native_resolution == (1280, 720) and source.resolution == (320, 180)
    frames = list(source)
    assert len(frames) == 280
    assert [f.index for f in frames[:3]] == [0, 1, 2]
    assert [f.t_ns for f in frames[:4]] == [0, 50_000_000, 100_000_000, 150_000_000]
    assert np.all(np.diff([f.t_ns for f in frames]) == 50_000_000)
    assert frames[0].image.shape == (180, 320, 3) and frames[0].image.dtype == np.uint8
    s = source.summary()
    assert s["frames"] == 280 and s["rate_hz"] == 20.0 and s["duration_s"] == 14.0
    assert s["resolution"] == [320, 180] and s["native_resolution"] == [1280, 720]


@needs_video
def test_real_video_gray_and_reiteration():
    gray = VideoSource(COCKATOO, gray=True)
    first = next(iter(gray)).image
    again = next(iter(gray)).image
    assert first.shape == (720, 1280) and np.array_equal(first, again)
    rgb = next(iter(VideoSource(COCKATOO))).image
    np.testing.assert_allclose(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), first, atol=1)


def test_written_video_is_rgb_with_container_times(tmp_path):
    write_video(tmp_path / "a.avi")
    source = VideoSource(tmp_path / "a.avi")
    frames = list(source)
    assert source.fps == 25.0 and len(frames) == len(source) == 10
    assert [f.t_ns for f in frames] == [i * 40_000_000 for i in range(10)]
    red = frames[5].image[..., 0].astype(int)
    assert abs(red.mean() - 100) < 3 and frames[5].image[..., 2].mean() < 3  # BGR was turned into RGB


def test_video_times_fall_back_to_frame_period(tmp_path, monkeypatch):
    write_video(tmp_path / "a.avi", n=6)

    real_capture = cv2.VideoCapture

    class NoTimes:
        """A capture whose container reports no timestamps (OpenCV's classes cannot be subclassed)."""

        def __init__(self, *args):
            self._capture = real_capture(*args)

        def __getattr__(self, name):
            return getattr(self._capture, name)

        def get(self, prop):
            return 0.0 if prop == cv2.CAP_PROP_POS_MSEC else self._capture.get(prop)

    monkeypatch.setattr(video_module.cv2, "VideoCapture", NoTimes)
    assert [f.t_ns for f in VideoSource(tmp_path / "a.avi")] == [i * 40_000_000 for i in range(6)]


def test_bad_videos_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        VideoSource(tmp_path / "none.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="empty.mp4"):
        VideoSource(tmp_path / "empty.mp4")
    (tmp_path / "text.mp4").write_text("not a video\n" * 100)
    with pytest.raises(InputError, match="text.mp4"):
        VideoSource(tmp_path / "text.mp4")
    write_video(tmp_path / "a.avi", n=2)
    with pytest.raises(InputError, match="resize"):
        VideoSource(tmp_path / "a.avi", resize=(0, 10))


# ------------------------------------------------------------------------------------------- images

def write_images(folder: Path, names: list[str], size=(40, 30)) -> list[np.ndarray]:
    folder.mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    images = []
    for name in names:
        rgb = rng.integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)
        assert cv2.imwrite(str(folder / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        images.append(rgb)
    return images


def test_natural_order_and_index_times(tmp_path):
    names = ["frame_10.png", "frame_2.png", "frame_1.png", "Frame_3.bmp"]
    images = write_images(tmp_path / "f", names)
    (tmp_path / "f" / "notes.txt").write_text("ignored")
    source = ImageFolderSource(tmp_path / "f", fps=4.0)
    assert [p.name for p in source.paths] == ["frame_1.png", "frame_2.png", "Frame_3.bmp", "frame_10.png"]
    frames = list(source)
    assert [f.t_ns for f in frames] == [0, 250_000_000, 500_000_000, 750_000_000]
    assert not source.timestamps_from_names and source.fps == 4.0 and len(source) == 4
    np.testing.assert_array_equal(frames[0].image, images[2])  # lossless, RGB order
    np.testing.assert_array_equal(frames[3].image, images[0])
    assert sorted(["img10", "img2", "img1"], key=natural_key) == ["img1", "img2", "img10"]


def test_nanosecond_names_give_times(tmp_path):
    stamps = [1_403_715_273_262_142_976 + k * 50_000_000 for k in range(3)]
    write_images(tmp_path / "ns", [f"{t}.png" for t in stamps])
    source = ImageFolderSource(tmp_path / "ns")
    assert source.timestamps_from_names and source.t_ns.tolist() == stamps
    assert source.fps == pytest.approx(20.0)
    # Small integers are frame numbers, not nanoseconds.
    write_images(tmp_path / "numbers", ["1.png", "2.png", "3.png"])
    numbered = ImageFolderSource(tmp_path / "numbers", fps=10.0)
    assert not numbered.timestamps_from_names and numbered.t_ns.tolist() == [0, 100_000_000, 200_000_000]


def test_gray_resize_and_summary(tmp_path):
    write_images(tmp_path / "f", ["a.jpg", "b.jpeg", "c.tif"], size=(40, 30))
    source = ImageFolderSource(tmp_path / "f", resize=(20, 16), gray=True)
    frames = list(source)
    assert all(f.image.shape == (16, 20) and f.image.dtype == np.uint8 for f in frames)
    s = source.summary()
    assert s["frames"] == 3 and s["resolution"] == [20, 16] and s["native_resolution"] == [40, 30]
    assert s["rate_hz"] == 10.0 and s["duration_s"] == pytest.approx(0.2)


def test_image_folder_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.md").write_text("x")
    with pytest.raises(InputError, match="no image files"):
        ImageFolderSource(tmp_path / "empty")
    with pytest.raises(InputError, match="not a folder"):
        ImageFolderSource(tmp_path / "missing")
    write_images(tmp_path / "bad", ["1.png", "2.png"])
    (tmp_path / "bad" / "3.png").write_bytes(b"\x89PNG garbage")
    source = ImageFolderSource(tmp_path / "bad")
    with pytest.raises(FormatError, match="unreadable image") as info:
        list(source)
    assert info.value.path == tmp_path / "bad" / "3.png"
    write_images(tmp_path / "mixed", ["1.png"], size=(40, 30))
    write_images(tmp_path / "mixed", ["2.png"], size=(41, 30))
    with pytest.raises(FormatError, match="41x30") as info:
        list(ImageFolderSource(tmp_path / "mixed"))
    assert info.value.path.name == "2.png"
    assert len(list(ImageFolderSource(tmp_path / "mixed", resize=(20, 15)))) == 2
    with pytest.raises(InputError, match="fps"):
        ImageFolderSource(tmp_path / "mixed", fps=0)


# ------------------------------------------------------------------------------------------- open_sequence

def test_open_sequence_dispatch(tmp_path):
    write_video(tmp_path / "clip.avi", n=3)
    write_images(tmp_path / "imgs", ["a.png", "b.png"])
    video = open_sequence(tmp_path / "clip.avi", resize=(32, 24))
    images = open_sequence(tmp_path / "imgs", gray=True, fps=5.0)
    assert isinstance(video, VideoSource) and video.resolution == (32, 24)
    assert isinstance(images, ImageFolderSource) and images.gray and images.fps == 5.0
    for source in (video, images):
        assert isinstance(source, FrameSource)
        assert source.summary()["frames"] == len(source) == len(list(source))
    with pytest.raises(InputError, match="no such file"):
        open_sequence(tmp_path / "nothing")
    (tmp_path / "mav0").mkdir()
    with pytest.raises(InputError, match="resize"):
        open_sequence(tmp_path, resize=(10, 10))
    with pytest.raises(InputError, match="cam0"):  # detected as EuRoC, but without cam0
        open_sequence(tmp_path / "mav0")


@pytest.mark.skipif(not (MICRO / "mav0").is_dir(), reason=f"real EuRoC data absent: {MICRO}")
def test_open_sequence_euroc():
    for path in (MICRO, MICRO / "mav0"):
        seq = open_sequence(path)
        assert isinstance(seq, EurocSequence) and isinstance(seq, FrameSource)
        assert len(seq) == 95 and seq.resize is None
    first = next(itertools.islice(iter(seq), 1))
    assert first.image.shape == (480, 752) and seq.summary()["format"] == "euroc"
