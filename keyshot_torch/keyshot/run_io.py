"""A key-shot run on disk: ``keyshots.json``, ``frames.csv`` and ``similarity.npz`` (written by
``keyshot video``, read back by ``keyshot score``).

* ``keyshots.json``: ``format``, ``version``, ``input`` (absolute path), ``source`` (the source's summary),
  ``fps``, ``frames``, ``frames_read`` (the frames the pass got, = ``frames``), ``frames_declared`` (what the
  source states: a video container's count), ``truncated`` (fewer read than declared), ``parameters``, ``segments`` [{``start``, ``end`` (inclusive), ``keyshot`` (null for a blank
  segment), ``kind`` (``view`` or ``blank``: near-uniform frames and the fades around them), ``cut`` (the segment
  starts at a cut), and ``image`` (path of the key-shot image inside the run folder) when written}], ``keyshots``,
  ``cuts`` (first frames of the segments that start at a cut), ``blank_stretches`` ([start, end] of every blank
  segment), ``keyframes``,
  ``loop_closures`` [{``frame``, ``matched_frame``, ``similarity``}], ``key_model_frames`` and the per-frame
  ``consistency`` (NaN written as null).
* ``frames.csv``: one row per frame, columns :data:`FRAME_COLUMNS` (floats written with Python's ``repr`` so
  they read back bit for bit; ``motion_flag`` empty when the motion estimate has no flag; ``sharpness`` the
  relative sharpness, :attr:`KeyShotResult.sharpness`, empty when not measured; a run written before that
  column reads back without it).
* ``similarity.npz``: ``similarity_matrix`` ``(K, N)``, ``scene_similarity`` ``(N, M)``,
  ``key_model_frames`` ``(M,)``.

Reading back gives the same :class:`KeyShotResult` (arrays as float64 / int64; ``parameters`` as JSON gives
them, i.e. tuples become lists).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ..files import write_atomic
from .result import KeyShotResult, LoopClosure, Segment

KEYSHOTS_JSON = "keyshots.json"
FRAMES_CSV = "frames.csv"
SIMILARITY_NPZ = "similarity.npz"
RUN_FORMAT = "keyshot-run"
RUN_VERSION = 1
FRAME_COLUMNS = ("index", "t_ns", "a", "b", "tx", "ty", "confidence", "mean_similarity", "consistency",
                 "segment", "is_keyshot", "is_keyframe", "motion_flag", "sharpness")
FRAME_COLUMNS_V1 = FRAME_COLUMNS[:-1]
"""The columns of a run written before the sharpness column (read back with the sharpness unknown)."""
_FLOAT_COLUMNS = ("a", "b", "tx", "ty", "confidence", "mean_similarity", "consistency")


@dataclass(frozen=True)
class KeyShotRun:
    """A run folder read back: the result, the input it was computed from, and the key-shot images.

    Attributes:
        result: the :class:`KeyShotResult`.
        input_path: the input (video file, image folder or EuRoC folder) as recorded.
        source: the source's summary at run time.
        keyshot_images: segment index -> image path (absolute) for the segments whose image was written.
    """

    result: KeyShotResult
    input_path: str
    source: dict = field(default_factory=dict)
    keyshot_images: dict[int, Path] = field(default_factory=dict)


def plain(value):
    """``value`` as plain JSON types (dataclasses, numpy scalars and arrays, tuples, paths included)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _float_text(value: float) -> str:
    return repr(float(value))


def write_keyshot_run(result: KeyShotResult, out_dir: str | Path, *, input_path: str | Path,
                      source: dict | None = None, keyshot_images: dict[int, str] | None = None,
                      reading: dict | None = None) -> None:
    """Write ``keyshots.json``, ``frames.csv`` and ``similarity.npz`` of ``result`` into ``out_dir``.

    Args:
        keyshot_images: segment index -> image path relative to ``out_dir``, for the images written.
        reading: ``frames_read``, ``frames_declared`` and ``truncated`` of the pass over the source (see
            :func:`keyshot_torch.keyshot.video_run.frames_reading`); default: every frame the result holds, as
            declared.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    keyshot_images = keyshot_images or {}
    segments = []
    for i, s in enumerate(result.segments):
        entry = {"start": s.start, "end": s.end, "keyshot": s.keyshot, "kind": s.kind, "cut": s.cut}
        if i in keyshot_images:
            entry["image"] = str(keyshot_images[i])
        segments.append(entry)
    document = {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "input": str(Path(input_path).resolve()),
        "source": plain(source or {}),
        "fps": float(result.fps),
        "frames": result.frames,
        **(reading or {"frames_read": result.frames, "frames_declared": result.frames, "truncated": False}),
        "parameters": plain(result.parameters),
        "segments": segments,
        "keyshots": list(result.keyshots),
        "cuts": list(result.cuts),
        "blank_stretches": [list(b) for b in result.blank_stretches],
        "keyframes": [int(k) for k in result.keyframes],
        "loop_closures": [{"frame": c.frame, "matched_frame": c.matched_frame, "similarity": float(c.similarity)}
                          for c in result.loop_closures],
        "key_model_frames": [int(f) for f in result.key_model_frames],
        "consistency": plain(np.asarray(result.consistency, dtype=float)),
    }
    text = json.dumps(document, indent=1, allow_nan=False)
    write_atomic(out_dir / KEYSHOTS_JSON, lambda p: p.write_text(text))
    write_atomic(out_dir / FRAMES_CSV, lambda p: _write_frames_csv(result, p))
    write_atomic(out_dir / SIMILARITY_NPZ, lambda p: _write_npz(result, p))


def _write_npz(result: KeyShotResult, path: Path) -> None:
    with open(path, "wb") as f:
        np.savez_compressed(f, similarity_matrix=np.asarray(result.similarity_matrix, dtype=float),
                            scene_similarity=np.asarray(result.scene_similarity, dtype=float),
                            key_model_frames=np.asarray(result.key_model_frames, dtype=np.int64))


def _write_frames_csv(result: KeyShotResult, path: Path) -> None:
    segment_of = result.segment_of()
    keyshots, keyframes = set(result.keyshots), set(result.keyframes)
    motion = np.asarray(result.motion, dtype=float)
    sharpness = (np.full(result.frames, np.nan) if result.sharpness is None
                 else np.asarray(result.sharpness, dtype=float))
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(FRAME_COLUMNS)
        for i in range(result.frames):
            writer.writerow([i, int(result.t_ns[i]), *(_float_text(v) for v in motion[i]),
                             _float_text(result.motion_confidence[i]), _float_text(result.mean_similarity[i]),
                             _float_text(result.consistency[i]), int(segment_of[i]), int(i in keyshots),
                             int(i in keyframes), result.motion_flags[i] or "",
                             "" if not np.isfinite(sharpness[i]) else _float_text(sharpness[i])])


# ----------------------------------------------------------------------------------------- reading

def _need(document: dict, key: str, path: Path):
    if key not in document:
        raise FormatError(path, f"missing key '{key}'")
    return document[key]


def _read_frames_csv(path: Path, frames: int) -> dict:
    if not path.is_file():
        raise FormatError(path, "file not found; a key-shot run folder needs frames.csv")
    columns = {name: [] for name in FRAME_COLUMNS}
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) not in (FRAME_COLUMNS, FRAME_COLUMNS_V1):
            raise FormatError(path, f"expected the header {','.join(FRAME_COLUMNS)}, got {header}", 1)
        names = tuple(header)
        for line, row in enumerate(reader, start=2):
            if len(row) != len(names):
                raise FormatError(path, f"expected {len(names)} fields, got {len(row)}", line)
            try:
                index = int(row[0])
                values = dict(zip(names, row))
                sharp = values.get("sharpness", "")
                columns["sharpness"].append(float(sharp) if sharp else math.nan)
                columns["index"].append(index)
                columns["t_ns"].append(int(values["t_ns"]))
                for name in _FLOAT_COLUMNS:
                    columns[name].append(float(values[name]))
                for name in ("segment", "is_keyshot", "is_keyframe"):
                    columns[name].append(int(values[name]))
                columns["motion_flag"].append(values["motion_flag"] or None)
            except ValueError as exc:
                raise FormatError(path, f"unreadable number ({exc})", line) from None
            if index != line - 2:
                raise FormatError(path, f"'index': expected {line - 2}, got {index}", line)
    if len(columns["index"]) != frames:
        raise FormatError(path, f"expected {frames} frame rows (keyshots.json 'frames'), got {len(columns['index'])}")
    return columns


def read_keyshot_run(run_dir: str | Path) -> KeyShotRun:
    """Read a run folder written by :func:`write_keyshot_run` (``keyshot video``)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a key-shot run folder (expected the --out folder of `keyshot video`)")
    json_path = run_dir / KEYSHOTS_JSON
    if not json_path.is_file():
        raise FormatError(json_path, "file not found; is this the --out folder of `keyshot video`?")
    try:
        document = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(json_path, f"not valid JSON ({exc})", getattr(exc, "lineno", None)) from None
    if not isinstance(document, dict) or document.get("format") != RUN_FORMAT:
        raise FormatError(json_path, f"expected 'format': '{RUN_FORMAT}'")
    frames = _need(document, "frames", json_path)
    if not isinstance(frames, int) or frames < 0:
        raise FormatError(json_path, f"'frames': expected a count >= 0, got {frames!r}")
    try:
        segments = tuple(Segment(int(s["start"]), int(s["end"]), None if s["keyshot"] is None else int(s["keyshot"]),
                                 str(s.get("kind", "view")), bool(s.get("cut", False)))
                         for s in _need(document, "segments", json_path))
        closures = tuple(LoopClosure(int(c["frame"]), int(c["matched_frame"]), float(c["similarity"]))
                         for c in _need(document, "loop_closures", json_path))
        keyframes = tuple(int(k) for k in _need(document, "keyframes", json_path))
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(json_path, f"malformed segments, loop_closures or keyframes ({exc!r})") from None
    columns = _read_frames_csv(run_dir / FRAMES_CSV, frames)
    npz_path = run_dir / SIMILARITY_NPZ
    if not npz_path.is_file():
        raise FormatError(npz_path, "file not found; a key-shot run folder needs similarity.npz")
    with np.load(npz_path) as npz:
        try:
            similarity_matrix, scene_similarity, key_model_frames = (
                npz["similarity_matrix"], npz["scene_similarity"], npz["key_model_frames"])
        except KeyError as exc:
            raise FormatError(npz_path, f"missing array {exc}") from None
    result = KeyShotResult(
        fps=float(_need(document, "fps", json_path)),
        t_ns=np.asarray(columns["t_ns"], dtype=np.int64),
        motion=np.asarray([columns[n] for n in ("a", "b", "tx", "ty")], dtype=float).T.reshape(frames, 4),
        motion_confidence=np.asarray(columns["confidence"], dtype=float),
        motion_flags=tuple(columns["motion_flag"]),
        mean_similarity=np.asarray(columns["mean_similarity"], dtype=float),
        consistency=np.asarray(columns["consistency"], dtype=float),
        segments=segments,
        keyframes=keyframes,
        loop_closures=closures,
        similarity_matrix=similarity_matrix,
        scene_similarity=scene_similarity,
        key_model_frames=key_model_frames,
        parameters=document.get("parameters", {}),
        sharpness=(None if np.isnan(columns["sharpness"]).all()
                   else np.asarray(columns["sharpness"], dtype=float)),
    )
    images = {i: run_dir / s["image"] for i, s in enumerate(document["segments"]) if s.get("image")}
    return KeyShotRun(result, str(document.get("input", "")), document.get("source", {}), images)
