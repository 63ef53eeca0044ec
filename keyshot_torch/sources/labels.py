"""Reader of ``labels.json`` (written by ``keyshot synth``, read by the synthetic-world reader and the scoring).

Layout (every key is checked; the optional ones may be absent):

``frames``        the number of frames, an integer >= 1
``fps``           optional: the frame rate, a finite number > 0
``segments``      ``[{start, end, kind, item}]``: ``start``/``end`` inclusive frame indices covering
                  ``0..frames-1`` in order; ``kind`` a string, ``item`` an item id (integer or string) or null
                  (both optional)
``revisits``      optional (default ``[]``): ``[{start, end, item, first_seen}]``, ``start <= end`` inside the
                  frames, ``item`` an item id, ``first_seen`` (optional) ``[start, end]`` of the first visit
``item_in_view``  optional: one item id or null per frame
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import FormatError, InputError


def read_labels(path: str | Path) -> dict:
    """Read and check a ``labels.json`` (module docstring); ``revisits`` is filled in as ``[]`` when absent.

    Raises:
        InputError: the file does not exist.
        FormatError: not JSON, or any key missing or malformed (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: labels file not found")
    try:
        labels = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"not valid JSON ({exc.msg})", exc.lineno) from None
    except UnicodeDecodeError:
        raise FormatError(path, "not valid JSON (not UTF-8 text)") from None
    except (ValueError, RecursionError) as exc:  # a number of over 4300 digits, or nesting too deep
        raise FormatError(path, f"not valid JSON ({type(exc).__name__}: {exc})") from None
    check_labels(labels, path)
    labels.setdefault("revisits", [])
    return labels


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_item(value, allow_none: bool) -> bool:
    return (value is None and allow_none) or _is_int(value) or isinstance(value, str)


def _frame(value, frames: int, where: Path | str, name: str) -> int:
    if not _is_int(value) or not 0 <= value < frames:
        raise FormatError(where, f"'{name}': expected a frame index in 0..{frames - 1}, got {value!r}")
    return value


def check_labels(labels, where: str | Path = "labels") -> None:
    """Raise :class:`FormatError` naming the key unless ``labels`` is as the module docstring says."""
    if not isinstance(labels, dict):
        raise FormatError(where, f"expected a JSON object, got {type(labels).__name__}")
    for key in ("frames", "segments"):
        if key not in labels:
            raise FormatError(where, f"missing key '{key}'")
    frames = labels["frames"]
    if not _is_int(frames) or frames <= 0:
        raise FormatError(where, f"'frames': expected a positive integer, got {frames!r}")
    fps = labels.get("fps", 1.0)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise FormatError(where, f"'fps': expected a frame rate > 0, got {fps!r}")
    segments = labels["segments"]
    if not isinstance(segments, list):
        raise FormatError(where, f"'segments': expected a list, got {type(segments).__name__}")
    expected_start = 0
    for i, segment in enumerate(segments):
        name = f"segments[{i}]"
        if not isinstance(segment, dict) or not {"start", "end"} <= set(segment):
            raise FormatError(where, f"'{name}': expected an object with start, end, kind, item")
        start, end = segment["start"], segment["end"]
        if not (_is_int(start) and _is_int(end)) or start != expected_start or not start <= end < frames:
            raise FormatError(where, f"'{name}': expected start {expected_start} and start <= end <= {frames - 1}, "
                                     f"got start {start!r}, end {end!r}")
        if not isinstance(segment.get("kind", ""), str) or not _is_item(segment.get("item"), allow_none=True):
            raise FormatError(where, f"'{name}': expected a string kind and an item id or null")
        expected_start = end + 1
    if expected_start != frames:
        raise FormatError(where, f"'segments': cover frames 0..{expected_start - 1}, expected 0..{frames - 1}")
    revisits = labels.get("revisits", [])
    if not isinstance(revisits, list):
        raise FormatError(where, f"'revisits': expected a list, got {type(revisits).__name__}")
    for i, revisit in enumerate(revisits):
        name = f"revisits[{i}]"
        if not isinstance(revisit, dict) or not {"start", "end", "item"} <= set(revisit):
            raise FormatError(where, f"'{name}': expected an object with start, end, item, first_seen")
        start = _frame(revisit["start"], frames, where, f"{name}.start")
        if _frame(revisit["end"], frames, where, f"{name}.end") < start:
            raise FormatError(where, f"'{name}': expected start <= end, got {start}, {revisit['end']}")
        if not _is_item(revisit["item"], allow_none=False):
            raise FormatError(where, f"'{name}.item': expected an item id, got {revisit['item']!r}")
        first_seen = revisit.get("first_seen", [0, 0])
        if not isinstance(first_seen, list) or len(first_seen) != 2:
            raise FormatError(where, f"'{name}.first_seen': expected [start, end], got {first_seen!r}")
        for k, value in enumerate(first_seen):
            _frame(value, frames, where, f"{name}.first_seen[{k}]")
    in_view = labels.get("item_in_view", [None] * frames)
    if (not isinstance(in_view, list) or len(in_view) != frames
            or not all(_is_item(v, allow_none=True) for v in in_view)):
        raise FormatError(where, f"'item_in_view': expected a list of {frames} item ids or nulls, one per frame")
