"""The run folder of ``keyshot video``: the key-shot method over a video file, an image folder or a EuRoC
folder (cam0), in one pass over the source.

The run folder (written under a temporary name beside ``DIR`` and renamed when complete, so a failed run
leaves nothing behind):

* ``keyshots.json``, ``frames.csv``, ``similarity.npz`` (see :mod:`keyshot_torch.keyshot.run_io`);
* ``keyshots/segment_XXX_frame_YYYYY.jpg``: the key-shot of every segment, at the source's resolution;
* ``thumbnails/frame_YYYYY.jpg``: both frames of every loop closure, small;
* ``consistency.png``, ``similarity_matrix.png``, ``scene_similarity.png`` (:mod:`keyshot_torch.keyshot.plots`);
* ``report.html`` (:mod:`keyshot_torch.keyshot.report`); ``keyshot_config.yaml``: the configuration used;
* ``timing.json``: the pass's wall-clock ``seconds`` and ``frames_per_second``, the only file that differs
  between two identical runs (:func:`keyshot_torch.files.write_timing`).

The pipeline's per-frame records (the material of its result) are appended to files in the staging folder
(``.records/``, removed before the folder is renamed) as they are made, so memory stays flat over a long
recording (:mod:`keyshot_torch.keyshot.spill`).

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
from contextlib import closing
from pathlib import Path

import yaml

from ..config import save_config
from ..errors import InputError
from ..files import TIMING_JSON, check_output, staged_directory, write_timing
from ..sources.open import thinned
from ..stream import drive, opencv_threads, staged_frames
from ..types import Frame
from .frame_store import RAW_BUFFER_BYTES, DecodedFrame, FrameKeeper, encode_frame, full_nbytes
from .plots import write_plots
from .report import REPORT_HTML, write_report
from .result import KeyShotResult
from .run_io import plain, write_keyshot_run
from .spill import RECORDS_DIR, spilled_records


KEYSHOT_DIR = "keyshots"


THUMBNAIL_DIR = "thumbnails"


CONFIG_FILE = "keyshot_config.yaml"


BUFFER_MARGIN = 8


SPARSE_ARCHIVE_STRIDE = 64
"""Archive stride when the pipeline reports its key models (their thumbnails are then taken at once, so the
archive is only a fallback: each archived thumbnail of a 720p video costs about 6 ms on the pipeline's thread)."""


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

    def close_segment(self, start: int, end: int, keyshot: int | None) -> None:
        if keyshot is not None:  # a blank segment has none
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
                self.keyshot(event.index)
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
    """Drive the streaming ``pipeline`` (``process(frame) -> events``, ``finish()``, ``result()``, ``latency``)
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

    def keep(frame: Frame):
        if frame.image is None:
            return None
        if full_nbytes(frame) * recent <= RAW_BUFFER_BYTES:
            return DecodedFrame(frame)
        return encode_frame(frame)

    def kept_first(pairs):
        for kept, frame in pairs:
            if kept is not None:
                keeper.add(kept)
            yield frame

    frames_in = thinned(source, stride, getattr(pipeline, "working_size", None))
    with opencv_threads(1), closing(staged_frames(frames_in, keep, prepare)) as pairs:
        run = drive(kept_first(pairs), pipeline, each=lambda frame, events: collector.handle(events, pipeline),
                    progress=progress, desc="keyshot video", total=total)
    if run.items == 0:
        raise InputError(f"{getattr(source, 'path', source)}: the source has no frames")
    return pipeline.result(), collector, time.perf_counter() - started


def _finish_images(result: KeyShotResult, collector: _Collector) -> tuple[dict[int, str], dict[int, str],
                                                                          dict[int, int]]:
    """Name the key-shot images per segment and gather the loop-closure thumbnails (paths relative)."""
    run_dir = collector.run_dir
    for segment in result.segments:  # events missed by the stream (e.g. emitted only by result())
        if segment.keyshot is not None:
            collector.keyshot(segment.keyshot)
    keyshot_images: dict[int, str] = {}
    for i, segment in enumerate(result.segments):
        source = None if segment.keyshot is None else collector.keyshot_files.get(segment.keyshot)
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


def prepare_out(out_dir: Path, overwrite: bool, inputs) -> None:
    """Refuse ``out_dir`` before any work: an input, or an existing non-empty folder without ``overwrite``
    (:func:`~keyshot_torch.files.check_output` for the rest)."""
    check_output(out_dir, inputs, kind="folder")
    if out_dir.exists():
        if any(out_dir.iterdir()) and not overwrite:
            raise InputError(f"{out_dir}: folder exists and is not empty (choose another --out or overwrite it)")


def frames_reading(source, frames_read: int) -> dict:
    """``frames_read``, ``frames_declared`` (what the source states: a video container's count) and
    ``truncated`` (the pass got fewer frames than declared: a truncated or damaged video)."""
    declared = len(source) if hasattr(source, "__len__") else frames_read
    if hasattr(source, "missing_frames"):
        missing = source.missing_frames(frames_read)
    else:
        missing = max(declared - frames_read, 0)
    return {"frames_read": int(frames_read), "frames_declared": int(declared or frames_read),
            "truncated": missing > 0}


def keyshot_pipeline_for(source, config=None):
    """``(pipeline, prepare)``: the streaming key-shot pipeline at the source's frame rate (unless the config
    fixes one), and its first stage (:meth:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline.measure`: the
    conversion of a frame to the working gray size and the motion estimation), for :func:`run_pass` to run in
    a thread ahead of the pipeline; the frames it returns must be processed in order."""
    from ..keyshot.pipeline import pipeline_for

    pipeline = pipeline_for(source, config)
    return pipeline, pipeline.measure


def write_video_run(source, pipeline, out_dir: str | Path, *, input_path: str | Path, config=None,
                    progress: bool = True, overwrite: bool = False, prepare=None) -> dict:
    """Run ``pipeline`` over ``source`` and write the run folder ``out_dir`` (see the module docstring).

    ``config`` (a dataclass) is saved as ``keyshot_config.yaml`` when given; ``prepare`` as for
    :func:`run_pass`. Returns the summary.
    """
    out_dir = Path(out_dir)
    inputs = (input_path, getattr(source, "path", None), getattr(source, "root", None))
    prepare_out(out_dir, overwrite, inputs)
    with staged_directory(out_dir, inputs=inputs) as tmp:
        with spilled_records(pipeline, tmp / RECORDS_DIR):
            result, collector, seconds = run_pass(source, pipeline, tmp, progress, prepare)
        keyshot_images, thumbnails, stored_as = _finish_images(result, collector)
        source_summary = source.summary()
        reading = frames_reading(source, result.frames)
        write_keyshot_run(result, tmp, input_path=input_path, source=source_summary, keyshot_images=keyshot_images,
                          reading=reading)
        if config is not None:
            save_config(config, tmp / CONFIG_FILE)
        summary = {
            "input": str(input_path),
            "format": source_summary.get("format", ""),
            "frames": result.frames,
            "frames_declared": reading["frames_declared"],
            "truncated": reading["truncated"],
            "fps": float(result.fps),
            "resolution": list(source_summary.get("resolution", [])),
            "segments": len(result.segments),
            "keyshots": len(result.keyshots),
            "keyframes": len(result.keyframes),
            "loop_closures": len(result.loop_closures),
            "key_models": len(result.key_model_frames),
            "analysed_every": int(getattr(pipeline, "stride", 1)),
            "latency_frames": int(pipeline.latency),
        }
        plots = write_plots(result, tmp)
        parameters = plain(result.parameters) or (plain(config) if config is not None else {})
        parameters_text = yaml.safe_dump(parameters, sort_keys=False) if parameters else ""
        timing = {"seconds": seconds, "frames_per_second": result.frames / seconds if seconds > 0 else 0.0}
        write_timing(tmp, timing)
        write_report(tmp, result, summary, plots, keyshot_images, thumbnails, stored_as, parameters_text,
                     TIMING_JSON)
    summary.update(timing)
    summary["keyshot_frames"] = ", ".join(map(str, result.keyshots))
    summary["out"] = str(out_dir)
    summary["report"] = str(out_dir / REPORT_HTML)
    return summary
