"""Files that appear whole: atomic writes and staged output folders.

Every output of the package is written under a temporary sibling name (``OUT.tmp-PID``) and renamed when
complete, so an interrupted or failed run never leaves a half-written file or folder at the path the user named;
on failure the temporary is removed, and an OSError about a temporary is reported with the user's path. No output
may write over, or delete, an input: :func:`check_output`, called by every command before its work and again by
the helpers below with the same ``inputs``.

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


OUTPUT_KINDS = ("file", "folder", "into")


def _absolute(path: str | Path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser()))


def _resolved(path: str | Path) -> Path:
    return _absolute(path).resolve()


def _inside(path: Path, folder: Path) -> bool:
    return path != folder and folder in path.parents


def check_output(path: str | Path, inputs=(), *, kind: str, names=(), replace_file: bool = False) -> Path:
    """Raise :class:`InputError` unless writing the output ``path`` can neither write over nor delete an input.

    Every command calls it on each output before any work, and the staging helpers below call it again.

    Args:
        path: the output as the user gave it.
        inputs: the paths the command reads (files or folders; None entries are ignored).
        kind: ``"file"`` (``path`` is replaced by one file), ``"folder"`` (``path`` is replaced by a whole
            folder: whatever was there is deleted) or ``"into"`` (files named ``names`` are put into the
            folder ``path``, created when missing; the rest of it is kept).
        names: for ``"into"``, the names that will be written (replaced) inside ``path``.
        replace_file: for ``"folder"``, accept an existing file at ``path`` (the library's
            :class:`StagedDirectory` replaces one; the commands refuse it).

    Refused: an output that is an input; an output that contains an input (replacing or deleting it would
    take the input with it; for ``"into"`` too, since the folder holds the input); a replaced path that exists
    inside an input folder (that would be writing over part of the input); an output of the wrong kind
    (a folder where a file goes and the reverse, or a path under an existing file).
    """
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"check_output kind {kind!r}: expected one of {OUTPUT_KINDS}")
    path = Path(path)
    target = _resolved(path)
    if target == target.parent:
        raise InputError(f"{path}: the root folder cannot be an output")
    if kind == "file" and path.is_dir():
        raise InputError(f"{path}: is a folder; expected a file name for this output")
    if kind != "file" and path.exists() and not path.is_dir() and not (kind == "folder" and replace_file):
        raise InputError(f"{path}: exists and is not a folder")
    ancestor = next((p for p in target.parents if p.exists()), None)
    if ancestor is not None and not ancestor.is_dir():
        raise InputError(f"{path}: cannot be created: {ancestor} is a file, not a folder")
    replaced = [target] if kind != "into" else [target / name for name in names]
    for given in inputs:
        if given is None:
            continue
        source = _resolved(given)
        if source == target:
            raise InputError(f"{path}: the output is also an input ({given}); choose another output path")
        if _inside(source, target):
            raise InputError(f"{path}: the output {'folder ' if kind == 'into' else ''}contains the input {given}"
                             f"{', which replacing it would delete' if kind == 'folder' else ''}; "
                             "choose another output path")
        for victim in replaced:
            if victim == source or _inside(source, victim):
                raise InputError(f"{path}: writing {victim.name} would replace the input {given}; "
                                 "choose another output path")
            if _inside(victim, source) and victim.exists():
                raise InputError(f"{path}: {'writing ' + victim.name + ' there' if kind == 'into' else 'it'} "
                                 f"would replace what is already inside the input folder {given}; "
                                 "choose another output path")
    return path


@contextmanager
def _user_paths(staging: Path, user: Path) -> Iterator[None]:
    """Re-raise an OSError about the temporary ``staging`` (or anything in it) as an InputError naming ``user``,
    the path the user gave: a message never shows an internal temporary name."""
    try:
        yield
    except OSError as exc:
        named = [os.fsdecode(f) for f in (exc.filename, exc.filename2) if isinstance(f, (str, bytes, os.PathLike))]
        if not any(p == staging or staging in p.parents for p in map(_absolute, named)):
            raise
        raise InputError(f"{user}: cannot write the output ({exc.strerror or type(exc).__name__})") from None


def write_atomic(path: str | Path, write: Callable[[Path], object], inputs=(), *, keep_suffix: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it over ``path``: no half-written
    file is ever seen at ``path``, and the temporary is removed when ``write`` fails. ``path`` is first checked
    against ``inputs`` (:func:`check_output`, kind ``"file"``).

    ``keep_suffix`` names the temporary ``STEM.tmp-PID.SUFFIX``, for writers that pick the format from the
    file's extension (ONNX's serialisers).
    """
    path = Path(path)
    _check_parent(path)
    check_output(path, inputs, kind="file")
    tmp = _sibling(path, "tmp", keep_suffix=keep_suffix)
    try:
        with _user_paths(_absolute(tmp), path):
            write(tmp)
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class StagedFile:
    """A text file written over time under a temporary sibling of ``path``: :meth:`commit` renames it over
    ``path``, :meth:`discard` removes it; until then ``path`` is untouched.

    As a ``with`` block it yields the open text file and commits when the block succeeds, discards when it fails.
    Raises InputError when ``path``'s folder does not exist or ``path`` is refused by :func:`check_output`
    against ``inputs``.
    """

    def __init__(self, path: str | Path, encoding: str = "utf-8", inputs=()):
        self.path = Path(path)
        _check_parent(self.path)
        check_output(self.path, inputs, kind="file")
        self.tmp = _sibling(self.path, "tmp")
        with _user_paths(_absolute(self.tmp), self.path):
            self.file: TextIO = open(self.tmp, "w", encoding=encoding)

    def commit(self) -> Path:
        self.file.close()
        with _user_paths(_absolute(self.tmp), self.path):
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
    fails), :meth:`discard` removes it; a file at ``out_dir`` is replaced too. ``out_dir`` is checked against
    ``inputs`` first (:func:`check_output`, kind ``"folder"``)."""

    def __init__(self, out_dir: str | Path, inputs=()):
        check_output(out_dir, inputs, kind="folder", replace_file=True)
        self.user = Path(out_dir)
        self.out_dir = _absolute(out_dir)
        self.path = _sibling(self.out_dir, "tmp")
        _remove(self.path)
        with _user_paths(self.path, self.user):
            self.path.mkdir(parents=True)

    def commit(self) -> Path:
        old = None
        with _user_paths(self.path, self.user):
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
        return self.user

    def discard(self) -> None:
        _remove(self.path)


@contextmanager
def staged_directory(out_dir: str | Path, *, inputs) -> Iterator[Path]:
    """Yield an empty temporary sibling of ``out_dir`` to fill; when the block succeeds it replaces ``out_dir``,
    when it fails it is removed: ``out_dir`` is never half-written (:class:`StagedDirectory`, ``inputs`` as
    there)."""
    staged = StagedDirectory(out_dir, inputs)
    try:
        with _user_paths(staged.path, staged.user):
            yield staged.path
        staged.commit()
    except BaseException:
        staged.discard()
        raise


@contextmanager
def staged_files(out_dir: str | Path, *, inputs) -> Iterator[Path]:
    """Yield a temporary folder beside ``out_dir`` to write files into; when the block succeeds each of them is
    moved into ``out_dir`` (created when missing; other files there are kept), so every output appears whole.
    The temporary folder is always removed. ``out_dir`` and every file moved into it are checked against
    ``inputs`` (:func:`check_output`, kind ``"into"``): before the block, and again before anything is moved."""
    check_output(out_dir, inputs, kind="into")
    out_dir, user = _absolute(out_dir), out_dir
    staging = _sibling(out_dir, "tmp", hidden=True)
    shutil.rmtree(staging, ignore_errors=True)
    try:
        with _user_paths(staging, user):
            staging.mkdir(parents=True)
            yield staging
            names = sorted(p.name for p in staging.iterdir())
            check_output(user, inputs, kind="into", names=names)
            out_dir.mkdir(parents=True, exist_ok=True)
            for name in names:
                os.replace(staging / name, out_dir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_text_atomic(path: str | Path, text: str, inputs=()) -> None:
    """Write ``text`` (UTF-8) to ``path`` with :func:`write_atomic`."""
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), inputs)


def write_csv_atomic(path: Path, header: list[str], rows: list[list], inputs=()) -> None:
    """Write a csv (``header`` then ``rows``, ``\\n`` line ends) with :func:`write_atomic`."""
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)

    write_atomic(path, write, inputs)


TIMING_JSON = "timing.json"


def timing_text(timing: dict) -> str:
    """``timing`` (plain JSON values: seconds, milliseconds, counts) as the text of ``timing.json``."""
    return json.dumps(timing, indent=1, allow_nan=False) + "\n"


def write_timing(out_dir: str | Path, timing: dict) -> Path:
    """Write ``out_dir/timing.json`` (atomically); returns its path."""
    path = Path(out_dir) / TIMING_JSON
    write_text_atomic(path, timing_text(timing))
    return path
