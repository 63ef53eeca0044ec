"""Video and image-folder sources, and open_sequence's dispatch."""
from __future__ import annotations

import itertools
import wave
from pathlib import Path

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.sources import video as video_module
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.sources.images import ImageFolderSource, natural_key
from keyshot_torch.sources.open import FrameSource, open_sequence, thinned
from keyshot_torch.sources.video import VideoFrame, VideoSource
from keyshot_torch.types import Frame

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
    # Gray is the full-range luma plane: it equals RGB2GRAY of the RGB conversion within 1 level except
    # where that conversion clips a saturated colour at 0 or 255 (measured: up to 6 there on frame 0).
    diff = np.abs(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(int) - first)
    clipped = ((rgb == 0) | (rgb == 255)).any(axis=2)
    assert diff[~clipped].max() <= 1 and diff.max() <= 8 and diff.mean() < 0.5


@needs_video
def test_real_video_thinned_gray_frames_match_full_frames():
    source = VideoSource(COCKATOO)
    fast, full = source.frames(every=70, gray_size=(512, 384)), iter(source)
    converted = 0
    for small, frame in zip(fast, full):
        assert (small.index, small.t_ns) == (frame.index, frame.t_ns)
        if small.index % 70:
            assert small.image is None
            continue
        converted += 1
        assert small.image.shape == (384, 512) and small.image.dtype == np.uint8
        expected = cv2.resize(cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY), (512, 384),
                              interpolation=cv2.INTER_AREA)
        diff = np.abs(small.image.astype(int) - expected)
        assert diff.mean() < 1.0 and diff.max() <= 10  # measured: mean <= 0.22, max 8 (clipped colours)
        np.testing.assert_array_equal(small.full_image(), frame.image)
    assert converted == 4 and next(fast, None) is None and next(full, None) is None


def test_written_video_is_rgb_with_container_times(tmp_path):
    write_video(tmp_path / "a.avi")
    source = VideoSource(tmp_path / "a.avi")
    frames = list(source)
    assert source.fps == 25.0 and len(frames) == len(source) == 10 and source.codec == "mjpeg"
    assert [f.t_ns for f in frames] == [i * 40_000_000 for i in range(10)]
    red = frames[5].image[..., 0].astype(int)
    assert abs(red.mean() - 100) < 3 and frames[5].image[..., 2].mean() < 3  # BGR was turned into RGB
    assert frames[5].image.flags.c_contiguous and frames[5].image.flags.writeable


def test_video_times_fall_back_to_frame_period(tmp_path, monkeypatch):
    write_video(tmp_path / "a.avi", n=6)
    monkeypatch.setattr(video_module, "_frame_time_ns", lambda decoded: 0)  # a container repeating zeros
    assert [f.t_ns for f in VideoSource(tmp_path / "a.avi")] == [i * 40_000_000 for i in range(6)]
    write_video(tmp_path / "b.avi", n=6, fps=30.0)
    monkeypatch.setattr(video_module, "_frame_time_ns", lambda decoded: None)  # no timestamps at all
    assert [f.t_ns for f in VideoSource(tmp_path / "b.avi")] == [round(i * 1e9 / 30) for i in range(6)]
    # A frame without a time between timed ones: the last timed frame plus the elapsed periods.
    monkeypatch.setattr(video_module, "_frame_time_ns", lambda decoded: None if decoded.pts == 3 else
                        -5_000_000 if decoded.pts == 0 else round(decoded.pts * 1e9 / 30))
    times = [f.t_ns for f in VideoSource(tmp_path / "b.avi")]
    assert times == [0, 33_333_333, 66_666_667, 100_000_000, 133_333_333, 166_666_667]


def test_frames_thin_and_convert_to_small_gray(tmp_path):
    write_video(tmp_path / "a.avi", n=10, size=(64, 48))
    source = VideoSource(tmp_path / "a.avi", resize=(32, 24))
    full = list(source)
    thin = list(source.frames(every=3))
    assert [(f.index, f.t_ns) for f in thin] == [(f.index, f.t_ns) for f in full]
    assert [f.image is None for f in thin] == [i % 3 != 0 for i in range(10)]
    for f in thin[::3]:
        assert type(f) is Frame and np.array_equal(f.image, full[f.index].image)

    small = list(source.frames(every=2, gray_size=(16, 12)))
    assert [f.index for f in small] == list(range(10)) and [f.image is None for f in small] == [False, True] * 5
    frame = small[4]
    assert isinstance(frame, VideoFrame) and frame.image.shape == (12, 16) and frame.image.dtype == np.uint8
    assert abs(frame.image.mean() - 0.299 * 80) < 3  # frame 4 is pure red 80: its full-range luma
    assert frame.full_shape == (24, 32, 3)  # known before converting
    image = frame.full_image()
    assert image.shape == (24, 32, 3) and np.array_equal(image, full[4].image)
    assert frame.full_image() is image and frame._decoded is None  # cached, the decoded picture released

    gray = VideoSource(tmp_path / "a.avi", gray=True)
    frame = next(iter(gray.frames(gray_size=(16, 12))))
    assert frame.full_shape == frame.full_image().shape == (48, 64)
    assert np.array_equal(frame.full_image(), next(iter(gray)).image)


def test_frames_bad_arguments(tmp_path):
    write_video(tmp_path / "a.avi", n=2)
    source = VideoSource(tmp_path / "a.avi")
    for every in (0, -1, 1.5, True):
        with pytest.raises(InputError, match="every"):
            source.frames(every=every)
    for size in ((0, 10), (16,), "big"):
        with pytest.raises(InputError, match="gray_size"):
            source.frames(gray_size=size)


def test_early_close_closes_the_container(tmp_path, monkeypatch):
    write_video(tmp_path / "a.avi", n=6)
    source = VideoSource(tmp_path / "a.avi")
    opened = []

    class Spy:
        """A container that records its close."""

        def __init__(self, container):
            self.container, self.closed = container, False
            opened.append(self)

        def __getattr__(self, name):
            return getattr(self.container, name)

        def close(self):
            self.closed = True
            self.container.close()

    real_open = VideoSource._open
    monkeypatch.setattr(VideoSource, "_open", lambda self: Spy(real_open(self)))
    frames = source.frames(every=2, gray_size=(16, 12))
    assert next(frames).index == 0 and not opened[0].closed
    frames.close()
    assert opened[0].closed
    assert len(list(source)) == 6 and opened[1].closed  # re-iterable, and a full pass closes too


def test_truncated_video_ends_quietly(tmp_path):
    path = tmp_path / "noise.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(20):  # noise: frames large enough that half the file holds several of them
        writer.write(rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8))
    writer.release()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    source = VideoSource(path)
    frames = list(source)
    assert len(source) == 20 and 5 < len(frames) < 20
    assert [f.index for f in frames] == list(range(len(frames)))
    capture = cv2.VideoCapture(str(path))
    opencv_count = 0
    while capture.read()[0]:
        opencv_count += 1
    capture.release()
    assert len(frames) == opencv_count  # the frames OpenCV's VideoCapture decoded


def test_bad_videos_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        VideoSource(tmp_path / "none.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="empty.mp4.*empty"):
        VideoSource(tmp_path / "empty.mp4")
    (tmp_path / "text.mp4").write_text("not a video\n" * 100)
    with pytest.raises(InputError, match="text.mp4.*cannot open"):
        VideoSource(tmp_path / "text.mp4")
    with wave.open(str(tmp_path / "sound.wav"), "wb") as sound:
        sound.setnchannels(1), sound.setsampwidth(2), sound.setframerate(8000)
        sound.writeframes(b"\0\0" * 800)
    with pytest.raises(InputError, match="sound.wav.*no video stream"):
        VideoSource(tmp_path / "sound.wav")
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


def test_names_too_long_for_int64_or_with_other_digits_are_not_times(tmp_path):
    big = 10 ** 19  # 20 digits: more than int64 holds
    write_images(tmp_path / "big", [f"{big + k * 50_000_000}.png" for k in range(3)])
    source = ImageFolderSource(tmp_path / "big", fps=5.0)
    assert not source.timestamps_from_names and source.t_ns.tolist() == [0, 200_000_000, 400_000_000]
    write_images(tmp_path / "sup", ["1\u00b2.png", "2\u00b2.png", "\u00b3.png", "\u0661\u0662.png"])
    source = ImageFolderSource(tmp_path / "sup")
    assert not source.timestamps_from_names and len(source) == 4
    assert [p.name for p in source.paths] == ["1\u00b2.png", "2\u00b2.png", "\u00b3.png", "\u0661\u0662.png"]
    assert sorted(["b\u00b22", "a10", "a9\u00b2"], key=natural_key) == ["a9\u00b2", "a10", "b\u00b22"]


def damaged_pngs(good: bytes) -> dict[str, bytes]:
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    return {"signature_only": good[:8], "header_cut": good[:20], "data_cut": good[:len(good) - 20],
            "crc": bytes(flipped), "no_iend": good[:-12], "empty": b""}


def test_damaged_pngs_are_one_format_error_and_nothing_on_stderr(tmp_path, capfd):
    write_images(tmp_path / "ok", ["0.png"], size=(64, 48))
    good = (tmp_path / "ok" / "0.png").read_bytes()
    for name, data in damaged_pngs(good).items():
        folder = tmp_path / name
        write_images(folder, ["0.png"], size=(64, 48))
        (folder / "1.png").write_bytes(data)
        source = ImageFolderSource(folder)
        with pytest.raises(FormatError, match="1.png: (damaged PNG|empty image file)"):
            source.image(1)
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == ""


def test_a_damaged_png_in_the_cli_is_one_line(tmp_path, capfd):
    from keyshot_torch.cli import main

    write_images(tmp_path / "f", ["0.png"], size=(64, 48))
    (tmp_path / "f" / "0.png").write_bytes((tmp_path / "f" / "0.png").read_bytes()[:8])
    assert main(["info", str(tmp_path / "f")]) == 2
    err = capfd.readouterr().err
    assert err.strip().splitlines() == [f"keyshot info: error: {tmp_path / 'f' / '0.png'}: damaged PNG: no IEND "
                                        "chunk (truncated)"]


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


# ------------------------------------------------------------------------------------------- thinned

def _same_frames_thinned(source, every: int) -> list:
    """thinned(source, every) against plain iteration: same indices and times, images only on the stride."""
    full, thin = list(source), list(thinned(source, every))
    assert [(f.index, f.t_ns) for f in thin] == [(f.index, f.t_ns) for f in full]
    for position, (a, b) in enumerate(zip(full, thin)):
        if position % every:
            assert b.image is None
        else:
            np.testing.assert_array_equal(a.image, b.image)
    return thin


def test_thinned_image_folder_reads_only_the_analysed_images(tmp_path, monkeypatch):
    write_images(tmp_path / "f", [f"{i}.png" for i in range(7)])
    source = ImageFolderSource(tmp_path / "f")
    _same_frames_thinned(source, 3)
    read = []
    real = ImageFolderSource.image
    monkeypatch.setattr(ImageFolderSource, "image", lambda self, i: read.append(i) or real(self, i))
    list(thinned(source, 3))
    assert read == [0, 3, 6]


def test_thinned_video_and_plain_iterables(tmp_path):
    write_video(tmp_path / "a.avi", n=7)
    _same_frames_thinned(VideoSource(tmp_path / "a.avi"), 2)
    frames = list(VideoSource(tmp_path / "a.avi"))
    _same_frames_thinned(frames, 4)  # any iterable of frames
    assert [f.image is None for f in thinned(frames, 1)] == [False] * 7
    small = list(thinned(VideoSource(tmp_path / "a.avi"), 3, gray_size=(32, 24)))
    assert [f.image.shape if f.image is not None else None for f in small] == [(24, 32), None, None] * 2 + [(24, 32)]
    for bad in (0, -1, 1.5):
        with pytest.raises(InputError, match="every"):
            thinned(frames, bad)


@pytest.mark.skipif(not (MICRO / "mav0").is_dir(), reason=f"real EuRoC data absent: {MICRO}")
def test_thinned_euroc_keeps_the_imu_of_every_frame():
    seq = open_sequence(MICRO)
    frames = list(itertools.islice(seq.frames(), 12))
    thin = list(itertools.islice(thinned(seq, 2), 12))
    assert [f.image is None for f in thin] == [False, True] * 6
    for a, b in zip(frames, thin):
        assert (a.index, a.t_ns) == (b.index, b.t_ns)
        np.testing.assert_array_equal(a.imu.t_ns, b.imu.t_ns)
    np.testing.assert_array_equal(thin[4].image, frames[4].image)
