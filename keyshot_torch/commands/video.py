"""``keyshot video INPUT --out DIR``: the key-shot method over a video file, an image folder or a EuRoC folder
(cam0), in one pass over the source, and its run folder.

The run folder (written under a temporary name beside ``DIR`` and renamed when complete, so a failed run
leaves nothing behind):

* ``keyshots.json``, ``frames.csv``, ``similarity.npz`` (see :mod:`keyshot_torch.keyshot.run_io`);
* ``keyshots/segment_XXX_frame_YYYYY.jpg``: the key-shot of every segment, at the source's resolution;
* ``thumbnails/frame_YYYYY.jpg``: both frames of every loop closure, small;
* ``consistency.png``, ``similarity_matrix.png``, ``scene_similarity.png`` (:mod:`keyshot_torch.keyshot.plots`);
* ``report.html`` (:mod:`keyshot_torch.keyshot.report`); ``keyshot_config.yaml``: the configuration used.

Images come from the single decoding pass. The pipeline analyses a source faster than the method's 10 fps
every ``stride``-th frame, so only those frames are converted (a video's straight to the working gray size by
the decoder, their colour image only when one is written) and kept. Two threads run ahead of the analysis
(both cores in use): one decodes, one converts the pipeline's copy to its working gray size and measures the
motion; both stop, and the source is closed, as soon as the pass ends or fails. :class:`FrameKeeper` holds the last
``latency + margin`` frames, decoded (:class:`DecodedFrame`, JPEG-encoded only when one is written) while
they fit in ``RAW_BUFFER_BYTES`` (2.8 MB a 720p frame), else encoded by the decoding thread (about 150 kB
a 720p frame), and a sparse archive of thumbnails over the whole pass. The pipeline reports a key-frame
at most its latency after the frame, and a segment's key-shot is one of its key-frames, so every key-frame's
image is written as a candidate when its event arrives and the candidates a closed segment did not choose
are deleted. A loop closure's matched frame (a key model's frame, far in the past) gets its thumbnail when
the key model is stored if the pipeline exposes ``key_model_frames``, else the nearest archived thumbnail
(named in the report when it is not the frame itself).
"""
from __future__ import annotations

import shutil
import time
from collections import OrderedDict
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from ..config import load_config, save_config
from ..errors import InputError
from ..files import staged_directory
from ..keyshot.plots import write_plots
from ..keyshot.report import REPORT_HTML, write_report
from ..keyshot.result import KeyShotResult
from ..keyshot.run_io import plain, write_keyshot_run
from ..sources.open import open_sequence, thinned
from ..stream import opencv_threads, staged_frames
from ..types import Frame

KEYSHOT_DIR = "keyshots"
THUMBNAIL_DIR = "thumbnails"
CONFIG_FILE = "keyshot_config.yaml"
JPEG_QUALITY = 92
THUMBNAIL_WIDTH = 240
BUFFER_MARGIN = 8
RAW_BUFFER_BYTES = 512 * 2**20
"""The recent frames are kept decoded (and JPEG-encoded only when one is needed) while they fit in this."""
SPARSE_ARCHIVE_STRIDE = 64
"""Archive stride when the pipeline reports its key models (their thumbnails are then taken at once, so the
archive is only a fallback: each archived thumbnail of a 720p video costs about 6 ms on the pipeline's thread)."""


def _bgr(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if image.ndim == 2 else cv2.COLOR_RGB2BGR)


def encode_jpeg(image: np.ndarray, width: int | None = None) -> bytes:
    """JPEG bytes of an RGB or gray uint8 image, resized to ``width`` (aspect kept) when given.

    Shape: ``(H, W)`` or ``(H, W, 3)``.
    """
    if width is not None and image.shape[1] > width:
        height = max(1, round(image.shape[0] * width / image.shape[1]))
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", _bgr(image), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise InputError(f"cannot encode an image of shape {image.shape} as JPEG")
    return data.tobytes()


@dataclass(frozen=True)
class EncodedFrame:
    """A frame as the run folder stores it: full-size JPEG bytes and a thumbnail's JPEG bytes."""

    index: int
    jpeg: bytes
    thumbnail: bytes


def full_image(frame: Frame) -> np.ndarray:
    """The frame's image at the source's size: ``full_image()`` of a video frame decoded to the working gray size
    (:meth:`~keyshot_torch.sources.video.VideoSource.frames`), else its ``image``."""
    full = getattr(frame, "full_image", None)
    return frame.image if full is None else full()


def full_nbytes(frame: Frame) -> int:
    """The size of :func:`full_image` of the frame, without converting a video frame."""
    shape = getattr(frame, "full_shape", None)
    return frame.image.nbytes if shape is None else int(np.prod(shape))


def encode_frame(frame: Frame, thumbnail_width: int = THUMBNAIL_WIDTH) -> EncodedFrame:
    image = full_image(frame)
    return EncodedFrame(frame.index, encode_jpeg(image), encode_jpeg(image, thumbnail_width))


class DecodedFrame:
    """A frame kept decoded, with the ``jpeg`` and ``thumbnail`` bytes of :class:`EncodedFrame` made on first use
    (from :func:`full_image`: a video frame's conversion to RGB also waits until then).

    Encoding every frame of a pass costs more than the whole analysis; only key-frame candidates and key-model
    frames are ever written.
    """

    def __init__(self, frame: Frame, thumbnail_width: int = THUMBNAIL_WIDTH):
        self.index = frame.index
        self.frame = frame
        self.thumbnail_width = thumbnail_width
        self._jpeg: bytes | None = None
        self._thumbnail: bytes | None = None

    @property
    def jpeg(self) -> bytes:
        if self._jpeg is None:
            self._jpeg = encode_jpeg(full_image(self.frame))
        return self._jpeg

    @property
    def thumbnail(self) -> bytes:
        if self._thumbnail is None:
            self._thumbnail = encode_jpeg(full_image(self.frame), self.thumbnail_width)
        return self._thumbnail


class FrameKeeper:
    """The last ``recent`` frames, and thumbnails of every ``stride``-th frame of the pass.

    Frames are :class:`EncodedFrame` s (JPEG bytes) or :class:`DecodedFrame` s (the decoded image, whose JPEG
    bytes are made when first asked for and then kept with it); :func:`run_pass` gives decoded ones while
    ``recent`` of them fit in ``RAW_BUFFER_BYTES``, encoded ones otherwise.

    Memory is bounded: ``recent`` frames (decoded, or about 150 kB each encoded at 720p) plus at most
    ``archive_size`` thumbnails; the stride doubles (dropping every other archived thumbnail) whenever the
    archive would grow beyond that.
    """

    def __init__(self, recent: int, archive_size: int = 512, stride: int = 1):
        if recent < 1 or archive_size < 2 or stride < 1:
            raise InputError(f"FrameKeeper: expected recent >= 1, archive_size >= 2 and stride >= 1, got {recent}, "
                             f"{archive_size}, {stride}")
        self.recent = recent
        self.archive_size = archive_size
        self.stride = stride
        self._frames: OrderedDict[int, EncodedFrame | DecodedFrame] = OrderedDict()
        self._archive: dict[int, bytes] = {}

    def add(self, frame: EncodedFrame | DecodedFrame) -> None:
        self._frames[frame.index] = frame
        while len(self._frames) > self.recent:
            self._frames.popitem(last=False)
        if frame.index % self.stride == 0:
            self._archive[frame.index] = frame.thumbnail
            if len(self._archive) > self.archive_size:
                self.stride *= 2
                self._archive = {i: data for i, data in self._archive.items() if i % self.stride == 0}

    def image(self, index: int) -> bytes | None:
        """Frame ``index`` as full-size JPEG bytes, when it is still among the recent ones."""
        frame = self._frames.get(index)
        return None if frame is None else frame.jpeg

    def thumbnail(self, index: int) -> tuple[int, bytes] | None:
        """``(stored frame, JPEG bytes)``: frame ``index`` itself when recent or archived, else the nearest
        archived frame; None before any frame."""
        if index in self._frames:
            return index, self._frames[index].thumbnail
        if index in self._archive:
            return index, self._archive[index]
        if not self._archive:
            return None
        nearest = min(self._archive, key=lambda i: (abs(i - index), i))
        return nearest, self._archive[nearest]


# ----------------------------------------------------------------------------------------- the pass

class _Collector:
    """Writes the images the report needs while the pipeline's events arrive.

    Every key-frame is a key-shot candidate (a segment's key-shot is one of its key-frames, chosen when the
    segment closes, possibly longer ago than the latency), so each key-frame's image is written when its event
    arrives, and the candidates a closed segment did not choose are deleted. The frames of new key models (a
    loop closure's matched frame is one) get a thumbnail at once when the pipeline exposes
    ``key_model_frames``.
    """

    def __init__(self, run_dir: Path, keeper: FrameKeeper):
        self.run_dir = run_dir
        self.keeper = keeper
        self.keyshot_files: dict[int, Path] = {}     # frame -> full-size image written
        self.thumbnails: dict[int, tuple[int, Path]] = {}  # frame -> (stored frame, thumbnail file)
        self._key_models_seen = 0
        (run_dir / KEYSHOT_DIR).mkdir()
        (run_dir / THUMBNAIL_DIR).mkdir()

    def keyshot(self, frame: int) -> None:
        if frame in self.keyshot_files:
            return
        jpeg = self.keeper.image(frame)
        if jpeg is not None:
            path = self.run_dir / KEYSHOT_DIR / f"frame_{frame:05d}.jpg"
            path.write_bytes(jpeg)
            self.keyshot_files[frame] = path

    def close_segment(self, start: int, end: int, keyshot: int) -> None:
        self.keyshot(keyshot)
        for frame in [f for f in self.keyshot_files if start <= f <= end and f != keyshot]:
            self.keyshot_files.pop(frame).unlink()

    def thumbnail(self, frame: int) -> None:
        if frame in self.thumbnails and self.thumbnails[frame][0] == frame:
            return
        found = self.keeper.thumbnail(frame)
        if found is not None:
            stored, data = found
            path = self.run_dir / THUMBNAIL_DIR / f"frame_{stored:05d}.jpg"
            path.write_bytes(data)
            self.thumbnails[frame] = (stored, path)

    def handle(self, events, pipeline=None) -> None:
        for event in events:
            if event.kind == "keyframe":
                self.keyshot(event.frame)
            elif event.kind == "segment" and event.segment is not None:
                self.close_segment(event.segment.start, event.segment.end, event.segment.keyshot)
            elif event.kind == "revisit" and event.loop_closure is not None:
                self.thumbnail(event.loop_closure.frame)
                self.thumbnail(event.loop_closure.matched_frame)
        key_models = getattr(pipeline, "key_model_frames", None)
        if key_models is not None:
            for frame in list(key_models)[self._key_models_seen:]:
                self.thumbnail(int(frame))
            self._key_models_seen = len(key_models)


def run_pass(source, pipeline, run_dir: Path, progress: bool = True, prepare=None
             ) -> tuple[KeyShotResult, _Collector, float]:
    """Drive the streaming ``pipeline`` (``process(frame) -> events``, ``flush()``, ``result()``, ``latency``)
    over ``source`` once, collecting images into ``run_dir``. Returns ``(result, collector, seconds)``.

    The source is read :func:`~keyshot_torch.sources.open.thinned` to the pipeline's ``stride`` (1 when it has
    none) and, when the pipeline states its ``working_size``, a video's analysed frames come at that gray size
    with their full image converted only when written. ``prepare(frame) -> frame`` runs on the pipeline's copy of
    each frame in a second thread between the decoding thread and the pipeline (:func:`staged_frames`; e.g. the
    conversion to the working size and the motion estimation). Recent analysed frames are kept decoded and encoded
    as JPEG only when written, unless ``latency + margin`` frames' worth of them would exceed
    ``RAW_BUFFER_BYTES``: then the decoding thread encodes every analysed frame (full size and thumbnail). The
    thumbnail archive takes every ``SPARSE_ARCHIVE_STRIDE``-th frame from the start when the pipeline exposes
    ``key_model_frames`` (it is only a fallback then), every analysed frame otherwise. Whether it returns or
    raises, the threads have stopped and the source is closed.
    """
    stride = int(getattr(pipeline, "stride", 1))
    recent = -(-(int(pipeline.latency) + BUFFER_MARGIN) // stride)  # analysed frames: the others are never kept
    reports_key_models = getattr(pipeline, "key_model_frames", None) is not None
    # archived frames are analysed ones: a multiple of the pipeline's stride near SPARSE_ARCHIVE_STRIDE
    archive_stride = stride * max(1, round(SPARSE_ARCHIVE_STRIDE / stride)) if reports_key_models else stride
    keeper = FrameKeeper(recent, stride=archive_stride)
    collector = _Collector(run_dir, keeper)
    total = len(source) if hasattr(source, "__len__") and len(source) > 0 else None
    started = time.perf_counter()
    count = 0

    def keep(frame: Frame):
        if frame.image is None:
            return None
        if full_nbytes(frame) * recent <= RAW_BUFFER_BYTES:
            return DecodedFrame(frame)
        return encode_frame(frame)

    frames_in = thinned(source, stride, getattr(pipeline, "working_size", None))
    with opencv_threads(1), closing(staged_frames(frames_in, keep, prepare)) as frames, \
            tqdm(total=total, desc="keyshot video", unit="frame", disable=not progress) as bar:
        for kept, frame in frames:
            if kept is not None:
                keeper.add(kept)
            collector.handle(pipeline.process(frame), pipeline)
            count += 1
            bar.update(1)
    if count == 0:
        raise InputError(f"{getattr(source, 'path', source)}: the source has no frames")
    collector.handle(pipeline.flush(), pipeline)
    result = pipeline.result()
    return result, collector, time.perf_counter() - started


def _finish_images(result: KeyShotResult, collector: _Collector) -> tuple[dict[int, str], dict[int, str],
                                                                          dict[int, int]]:
    """Name the key-shot images per segment and gather the loop-closure thumbnails (paths relative)."""
    run_dir = collector.run_dir
    for segment in result.segments:  # events missed by the stream (e.g. emitted only by result())
        collector.keyshot(segment.keyshot)
    keyshot_images: dict[int, str] = {}
    for i, segment in enumerate(result.segments):
        source = collector.keyshot_files.get(segment.keyshot)
        if source is None:
            continue
        name = Path(KEYSHOT_DIR) / f"segment_{i:03d}_frame_{segment.keyshot:05d}.jpg"
        shutil.copyfile(source, run_dir / name)
        keyshot_images[i] = name.as_posix()
    for source in collector.keyshot_files.values():
        source.unlink()
    for closure in result.loop_closures:
        collector.thumbnail(closure.frame)
        collector.thumbnail(closure.matched_frame)
    thumbnails = {f: p.relative_to(run_dir).as_posix() for f, (_, p) in collector.thumbnails.items()}
    stored_as = {f: stored for f, (stored, _) in collector.thumbnails.items() if stored != f}
    return keyshot_images, thumbnails, stored_as


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(f"{out_dir}: exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise InputError(f"{out_dir}: folder exists and is not empty (choose another --out or overwrite it)")


def keyshot_pipeline_for(source, config=None):
    """``(pipeline, prepare)``: the streaming key-shot pipeline at the source's frame rate (unless the config
    fixes one), and its first stage (:meth:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline.measure`: the
    conversion of a frame to the working gray size and the motion estimation), for :func:`run_pass` to run in
    a thread ahead of the pipeline; the frames it returns must be processed in order."""
    from ..keyshot.pipeline import pipeline_for

    pipeline = pipeline_for(source, config)
    return pipeline, pipeline.measure


def video_command(input: str | Path, out_dir: str | Path, config_path: str | Path | None = None,
                  progress: bool = True, overwrite: bool = False) -> dict:
    """The whole ``keyshot video`` run; returns its one-screen summary (plain values).

    Args:
        input: a video file, an image folder or a EuRoC folder (its cam0 is used).
        out_dir: the run folder; it must not exist or be empty, unless ``overwrite`` (then it is replaced).
        config_path: YAML of :class:`KeyShotConfig` (default: the method's published values).
    """
    from ..keyshot.config import KeyShotConfig

    out_dir = Path(out_dir)
    _prepare_out(out_dir, overwrite)
    source = open_sequence(input)
    config = load_config(KeyShotConfig, config_path)
    pipeline, prepare = keyshot_pipeline_for(source, config)
    return write_video_run(source, pipeline, out_dir, input_path=input, config=config, progress=progress,
                           overwrite=overwrite, prepare=prepare)


def write_video_run(source, pipeline, out_dir: str | Path, *, input_path: str | Path, config=None,
                    progress: bool = True, overwrite: bool = False, prepare=None) -> dict:
    """Run ``pipeline`` over ``source`` and write the run folder ``out_dir`` (see the module docstring).

    ``config`` (a dataclass) is saved as ``keyshot_config.yaml`` when given; ``prepare`` as for
    :func:`run_pass`. Returns the summary.
    """
    out_dir = Path(out_dir)
    _prepare_out(out_dir, overwrite)
    with staged_directory(out_dir) as tmp:
        result, collector, seconds = run_pass(source, pipeline, tmp, progress, prepare)
        keyshot_images, thumbnails, stored_as = _finish_images(result, collector)
        source_summary = source.summary()
        write_keyshot_run(result, tmp, input_path=input_path, source=source_summary, keyshot_images=keyshot_images)
        if config is not None:
            save_config(config, tmp / CONFIG_FILE)
        summary = {
            "input": str(input_path),
            "format": source_summary.get("format", ""),
            "frames": result.frames,
            "fps": float(result.fps),
            "resolution": list(source_summary.get("resolution", [])),
            "segments": len(result.segments),
            "keyshots": len(result.keyshots),
            "keyframes": len(result.keyframes),
            "loop_closures": len(result.loop_closures),
            "key_models": len(result.key_model_frames),
            "analysed_every": int(getattr(pipeline, "stride", 1)),
            "latency_frames": int(pipeline.latency),
            "seconds": seconds,
            "frames_per_second": result.frames / seconds if seconds > 0 else 0.0,
        }
        plots = write_plots(result, tmp)
        parameters = plain(result.parameters) or (plain(config) if config is not None else {})
        parameters_text = yaml.safe_dump(parameters, sort_keys=False) if parameters else ""
        write_report(tmp, result, summary, plots, keyshot_images, thumbnails, stored_as, parameters_text)
    summary["keyshot_frames"] = ", ".join(map(str, result.keyshots))
    summary["out"] = str(out_dir)
    summary["report"] = str(out_dir / REPORT_HTML)
    return summary
