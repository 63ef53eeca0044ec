"""``keyframes.csv``: ``t_ns,frame_index,reason``, one row per key-frame, as ``keyshot select`` and ``keyshot
odometry`` write it and ``keyshot reconstruct`` reads it."""
from __future__ import annotations

from pathlib import Path

from ..errors import FormatError, InputError
from ..files import write_csv_atomic
from . import csvio
from .euroc import EurocSequence


def write_keyframes_csv(path: str | Path, decisions) -> None:
    """``keyframes.csv`` (``t_ns,frame_index,reason``, one row per key-frame :class:`Decision`), atomically."""
    write_csv_atomic(Path(path), ["t_ns", "frame_index", "reason"],
                      [[d.t_ns, d.index, d.reason] for d in decisions])


def read_keyframes_csv(path: str | Path, sequence: EurocSequence) -> list[tuple[int, int]]:
    """``(frame_index, t_ns)`` of every row of a ``keyframes.csv``, checked against ``sequence``."""
    path = Path(path)
    rows = csvio.read_rows(path, widths=(2, 3))
    if rows and rows[0][1][0] == "t_ns":
        rows = rows[1:]
    if not rows:
        raise InputError(f"{path}: no key-frames listed (expected rows t_ns,frame_index,reason)")
    keyframes = []
    last = len(sequence) - 1
    for line, fields in rows:
        t_ns = csvio.to_int(path, line, fields[0], "t_ns")
        index = csvio.to_int(path, line, fields[1], "frame_index")
        if not 0 <= index <= last:
            raise InputError(f"{path}:{line}: frame_index {index} is not in the sequence {sequence.root} "
                             f"(it has frames 0..{last})")
        if int(sequence.cam0_t_ns[index]) != t_ns:
            raise InputError(f"{path}:{line}: t_ns {t_ns} is not the time of frame {index} of "
                             f"{sequence.root} ({int(sequence.cam0_t_ns[index])}); was the list made for "
                             "another sequence?")
        if keyframes and index <= keyframes[-1][0]:
            raise FormatError(path, f"frame_index {index} after {keyframes[-1][0]}: expected increasing "
                                    "frame indices", line)
        keyframes.append((index, t_ns))
    return keyframes
