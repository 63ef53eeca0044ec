"""Files that appear whole: atomic writes and staged output folders.

Every output of the package is written under a temporary sibling name and renamed when complete, so an interrupted
or failed run never leaves a half-written file or folder at the path the user named.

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
from typing import Iterator

from .errors import InputError


def write_atomic(path: str | Path, write) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it over ``path``: no half-written
    file is ever seen at ``path``, and the temporary is removed when ``write`` fails."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"{path}: parent folder {path.parent} does not exist")
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


@contextmanager
def staged_directory(out_dir: str | Path) -> Iterator[Path]:
    """Yield an empty temporary sibling of ``out_dir`` to fill; when the block succeeds it replaces ``out_dir``
    (an existing one is renamed aside first and removed last), when it fails it is removed: ``out_dir`` is never
    half-written."""
    out_dir = Path(out_dir)
    staging = out_dir.with_name(f"{out_dir.name}.tmp-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        staging.mkdir(parents=True)
        yield staging
        old = None
        if out_dir.exists():
            old = out_dir.with_name(f"{out_dir.name}.old-{os.getpid()}")
            out_dir.rename(old)
        staging.rename(out_dir)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


@contextmanager
def staged_files(out_dir: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``out_dir`` to write files into; when the block succeeds each of them is
    moved into ``out_dir`` (created when missing; other files there are kept), so every output appears whole.
    The temporary folder is always removed."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    staging = out_dir.with_name(f".{out_dir.name}.tmp-{os.getpid()}")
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
