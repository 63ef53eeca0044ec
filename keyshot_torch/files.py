"""Files that appear whole: atomic writes and staged output folders.

Every output of the package is written under a temporary sibling name (``OUT.tmp-PID``) and renamed when
complete, so an interrupted or failed run never leaves a half-written file or folder at the path the user named;
on failure the temporary is removed.

* :func:`write_atomic` (and :func:`write_text_atomic`, :func:`write_csv_atomic`): one file written by a callback.
* :class:`StagedFile`: a text file streamed over time, then committed or discarded.
* :class:`StagedDirectory` (and the block form :func:`staged_directory`): a whole folder that replaces ``out_dir``.
* :func:`staged_files`: files merged into an existing folder, each appearing whole.

Wall-clock timings are kept apart from results: a command that measures its own time writes it to ``timing.json``
beside its results (:func:`write_timing`), never into them, so the results files of two identical runs are
byte-identical and the timing files are the only ones that differ (``docs/architecture.md``, "Results and
timings", lists them per command).
"""
from __future__ import annotations

import csv
import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, TextIO

from .errors import InputError


def _sibling(path: Path, tag: str, *, hidden: bool = False, keep_suffix: bool = False) -> Path:
    """``path``'s sibling ``[.]NAME.TAG-PID`` (``STEM.TAG-PID.SUFFIX`` with ``keep_suffix``)."""
    stem, suffix = (path.stem, path.suffix) if keep_suffix else (path.name, "")
    return path.with_name(f"{'.' if hidden else ''}{stem}.{tag}-{os.getpid()}{suffix}")


def _check_parent(path: Path) -> None:
    if not path.parent.is_dir():
        raise InputError(f"{path}: parent folder {path.parent} does not exist")


def _remove(path: Path, ignore_errors: bool = True) -> None:
    """Remove a file or a folder tree (a missing one is no error)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=ignore_errors)
    else:
        path.unlink(missing_ok=True)


def write_atomic(path: str | Path, write: Callable[[Path], object], *, keep_suffix: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it over ``path``: no half-written
    file is ever seen at ``path``, and the temporary is removed when ``write`` fails.

    ``keep_suffix`` names the temporary ``STEM.tmp-PID.SUFFIX``, for writers that pick the format from the
    file's extension (ONNX's serialisers).
    """
    path = Path(path)
    _check_parent(path)
    tmp = _sibling(path, "tmp", keep_suffix=keep_suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class StagedFile:
    """A text file written over time under a temporary sibling of ``path``: :meth:`commit` renames it over
    ``path``, :meth:`discard` removes it; until then ``path`` is untouched.

    As a ``with`` block it yields the open text file and commits when the block succeeds, discards when it fails.
    Raises InputError when ``path``'s folder does not exist.
    """

    def __init__(self, path: str | Path, encoding: str = "utf-8"):
        self.path = Path(path)
        _check_parent(self.path)
        self.tmp = _sibling(self.path, "tmp")
        self.file: TextIO = open(self.tmp, "w", encoding=encoding)

    def commit(self) -> Path:
        self.file.close()
        os.replace(self.tmp, self.path)
        return self.path

    def discard(self) -> None:
        self.file.close()
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> TextIO:
        return self.file

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


class StagedDirectory:
    """An empty temporary sibling folder (:attr:`path`) of ``out_dir`` to fill: :meth:`commit` puts it in place of
    ``out_dir`` (an existing ``out_dir`` is renamed aside first and removed last, and put back if the rename
    fails), :meth:`discard` removes it."""

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.path = _sibling(self.out_dir, "tmp")
        _remove(self.path)
        self.path.mkdir(parents=True)

    def commit(self) -> Path:
        old = None
        if self.out_dir.exists() or self.out_dir.is_symlink():
            old = _sibling(self.out_dir, "old")
            os.replace(self.out_dir, old)
        try:
            os.replace(self.path, self.out_dir)
        except BaseException:
            if old is not None:
                os.replace(old, self.out_dir)
            raise
        if old is not None:
            _remove(old, ignore_errors=False)
        return self.out_dir

    def discard(self) -> None:
        _remove(self.path)


@contextmanager
def staged_directory(out_dir: str | Path) -> Iterator[Path]:
    """Yield an empty temporary sibling of ``out_dir`` to fill; when the block succeeds it replaces ``out_dir``,
    when it fails it is removed: ``out_dir`` is never half-written (:class:`StagedDirectory`)."""
    staged = StagedDirectory(out_dir)
    try:
        yield staged.path
        staged.commit()
    except BaseException:
        staged.discard()
        raise


@contextmanager
def staged_files(out_dir: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``out_dir`` to write files into; when the block succeeds each of them is
    moved into ``out_dir`` (created when missing; other files there are kept), so every output appears whole.
    The temporary folder is always removed."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    staging = _sibling(out_dir, "tmp", hidden=True)
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        yield staging
        out_dir.mkdir(parents=True, exist_ok=True)
        for path in sorted(staging.iterdir()):
            os.replace(path, out_dir / path.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` with :func:`write_atomic`."""
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_csv_atomic(path: Path, header: list[str], rows: list[list]) -> None:
    """Write a csv (``header`` then ``rows``, ``\\n`` line ends) with :func:`write_atomic`."""
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)

    write_atomic(path, write)


TIMING_JSON = "timing.json"


def timing_text(timing: dict) -> str:
    """``timing`` (plain JSON values: seconds, milliseconds, counts) as the text of ``timing.json``."""
    return json.dumps(timing, indent=1, allow_nan=False) + "\n"


def write_timing(out_dir: str | Path, timing: dict) -> Path:
    """Write ``out_dir/timing.json`` (atomically); returns its path."""
    path = Path(out_dir) / TIMING_JSON
    write_text_atomic(path, timing_text(timing))
    return path
