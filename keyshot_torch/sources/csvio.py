"""Strict parsing of small text tables (EuRoC csv, TUM, KITTI): every error names the file and line.

A table is read as rows of string fields; blank lines and lines starting with ``#`` are skipped (EuRoC
headers start with ``#``). The helpers below turn fields into numbers, raising
:class:`~keyshot_torch.errors.FormatError` with the 1-based line number on anything unexpected.
"""
from __future__ import annotations

import math
import re
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError


def read_rows(path: str | Path, *, delimiter: str | None = ",",
              widths: int | tuple[int, int | None] | None = None) -> list[tuple[int, list[str]]]:
    """Non-blank, non-comment rows of a text table as ``(line_number, fields)``.

    Args:
        path: the file; a missing file raises :class:`InputError`.
        delimiter: field separator; ``None`` splits on runs of whitespace (TUM, KITTI).
        widths: the number of fields per row: an int, or ``(least, most)`` with ``most=None`` for no
            upper bound; ``None`` accepts any.
    Fields are stripped of surrounding whitespace.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a leading byte-order mark is skipped, as evo does
    except UnicodeDecodeError:
        raise FormatError(path, "not a UTF-8 text file") from None
    least, most = (widths, widths) if isinstance(widths, int) else (widths or (0, None))
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(delimiter)]
        if len(fields) < least or (most is not None and len(fields) > most):
            raise FormatError(path, f"expected {_describe(least, most)} fields, got {len(fields)}", number)
        rows.append((number, fields))
    return rows


def _describe(least: int, most: int | None) -> str:
    if most is None:
        return f"at least {least}"
    return str(least) if least == most else f"{least} to {most}"


_INTEGER = re.compile(r"[+-]?[0-9]+")
_NUMBER_CHARACTERS = re.compile(r"[0-9+\-.eEinfatyINFATY]+")


def to_int(path: Path, line: int, text: str, field: str) -> int:
    """An integer field (timestamps in ns) of ASCII digits; decimals, exponents, ``1_000`` and other scripts' digits
    are rejected."""
    if not _INTEGER.fullmatch(text):
        raise FormatError(path, f"{field}: expected an integer, got {text!r}", line)
    if len(text) > 40:
        raise FormatError(path, f"{field}: an integer of {len(text)} digits does not fit in int64", line)
    return int(text)


def to_float(path: Path, line: int, text: str, field: str) -> float:
    """A finite float field written with ASCII characters (no ``1_0``, no other scripts' digits)."""
    try:
        if not _NUMBER_CHARACTERS.fullmatch(text):
            raise ValueError(text)
        value = float(text)
    except ValueError:
        raise FormatError(path, f"{field}: expected a number, got {text!r}", line) from None
    if not math.isfinite(value):
        raise FormatError(path, f"{field}: expected a finite number, got {text!r}", line)
    return value


# The largest time in seconds whose nanoseconds fit int64 (the year 2262).
_LARGEST_SECONDS = Decimal(2**63 - 1).scaleb(-9)


def seconds_to_ns(path: Path, line: int, text: str, field: str = "timestamp") -> int:
    """A time in seconds written as decimal text, converted exactly (no float rounding) to int ns.

    A time beyond int64 nanoseconds (``|t| > 9223372036.85 s``, the year 2262) raises FormatError; the message
    says when it looks like nanoseconds or microseconds written where seconds belong (EuRoC-style stamps in a
    TUM file).
    """
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise FormatError(path, f"{field}: expected a time in seconds, got {text!r}", line) from None
    if not value.is_finite():
        raise FormatError(path, f"{field}: expected a finite time, got {text!r}", line)
    if value.copy_abs() > _LARGEST_SECONDS:  # copy_abs: exact, where abs() overflows on 1e999999999
        raise FormatError(path, f"{field}: {text} s is beyond the year 2262; {_unit_hint(value)}", line)
    return int((value * 1_000_000_000).to_integral_value())


def _unit_hint(seconds: Decimal) -> str:
    size = seconds.copy_abs()
    if 10**17 <= size < 2**63 and seconds == seconds.to_integral_value():
        unit, shift = "nanoseconds (EuRoC style)", -9
    elif 10**14 <= size < 10**17 and seconds == seconds.to_integral_value():
        unit, shift = "microseconds", -6
    else:
        return "expected a time in seconds"
    return (f"the stamps look like {unit}, but these times are seconds (as {seconds.scaleb(shift)}): "
            "convert the file's stamps to seconds")


def ns_to_seconds_text(t_ns: int) -> str:
    """Exact decimal seconds with 9 decimals, the inverse of :func:`seconds_to_ns`."""
    t_ns = int(t_ns)
    sign = "-" if t_ns < 0 else ""
    whole, frac = divmod(abs(t_ns), 1_000_000_000)
    return f"{sign}{whole}.{frac:09d}"


def float_columns(path: Path, rows: list[tuple[int, list[str]]], first: int, count: int,
                  names: list[str] | None = None) -> np.ndarray:
    """Columns ``first .. first+count-1`` of every row as floats.

    Shape: ``(len(rows), count)`` float64.
    """
    out = np.empty((len(rows), count))
    for i, (line, fields) in enumerate(rows):
        for j in range(count):
            name = names[j] if names else f"column {first + j + 1}"
            out[i, j] = to_float(path, line, fields[first + j], name)
    return out


def int_column(path: Path, rows: list[tuple[int, list[str]]], column: int = 0,
               name: str = "timestamp [ns]") -> np.ndarray:
    """Column ``column`` of every row as integers. Shape: ``(len(rows),)`` int64."""
    values = [to_int(path, line, fields[column], name) for line, fields in rows]
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        bad = next(i for i, v in enumerate(values) if not -2**63 <= v < 2**63)
        raise FormatError(path, f"{name}: {values[bad]} does not fit in int64", rows[bad][0]) from None


def check_increasing(path: Path, t_ns: np.ndarray, lines: list[int] | np.ndarray,
                     what: str = "timestamp") -> None:
    """Raise FormatError at the first line whose time is not strictly greater than the previous one."""
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise FormatError(path, f"{what} {int(t_ns[i])} is not greater than the previous {int(t_ns[i - 1])} "
                                f"(line {lines[i - 1]}); expected strictly increasing times", int(lines[i]))


def first_of_duplicates(path: Path, t_ns: np.ndarray, lines: list[int] | np.ndarray,
                        what: str = "timestamp") -> np.ndarray:
    """Indices that keep the first row of each run of equal times; decreasing times raise FormatError.

    Shape: ``(N,)`` -> ``(M,)`` int indices, ``M <= N``.
    """
    steps = np.diff(t_ns)
    back = np.flatnonzero(steps < 0)
    if len(back):
        i = int(back[0]) + 1
        raise FormatError(path, f"{what} {int(t_ns[i])} is earlier than the previous {int(t_ns[i - 1])} "
                                f"(line {lines[i - 1]}); expected increasing times", int(lines[i]))
    return np.concatenate([[0], np.flatnonzero(steps > 0) + 1]) if len(t_ns) else np.zeros(0, int)


def unit_quaternions(path: Path, quats: np.ndarray, lines: list[int] | np.ndarray,
                     tolerance: float = 1e-2) -> np.ndarray:
    """Normalise quaternions read from a file; a norm off 1 by more than ``tolerance`` raises FormatError.

    Files round quaternions to a few digits, so their norms are only close to 1.
    Shape: ``(N, 4)`` -> ``(N, 4)``.
    """
    with np.errstate(over="ignore"):  # a component near 1e154 squares to infinity: a bad norm, said below
        norms = np.linalg.norm(quats, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= tolerance))
    if len(bad):
        i = int(bad[0])
        raise FormatError(path, f"quaternion has norm {norms[i]:.6g}; expected a unit quaternion", int(lines[i]))
    return quats / norms[:, None]
