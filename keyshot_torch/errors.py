"""Typed errors. Every message names the file (and line or field) and what was expected.

The CLI turns any :class:`KeyshotError` into one line on stderr and exit code 2.
"""
from __future__ import annotations

from pathlib import Path


class KeyshotError(Exception):
    """Base of every error this package raises on purpose."""


class InputError(KeyshotError, ValueError):
    """Bad user input: a missing path, a bad argument value, an unusable sequence."""


class FormatError(KeyshotError, ValueError):
    """A file exists but its content is malformed.

    Args:
        path: the file.
        message: what is wrong and what was expected.
        line: 1-based line number in the file, when known.
    """

    def __init__(self, path: str | Path, message: str, line: int | None = None):
        self.path = Path(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {message}")


class ShapeError(KeyshotError, ValueError):
    """A tensor or array has the wrong shape, dtype or contains NaN."""
