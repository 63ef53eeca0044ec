"""The key-shot pipeline's per-frame records, kept in memory or spilled to files as they are made.

:class:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline` keeps what its result
(:class:`~keyshot_torch.keyshot.result.KeyShotResult`) is made of: every frame's time and, per analysed frame,
the motion ``(a, b, tx, ty)``, its confidence and flag, the mean cell similarity, the consistency, the
6 x 6 x 16 scene histogram (float16) and the similarity row to the key models. That grows with the stream (about
1.4 kB an analysed frame, 50 MB an hour at 10 fps). :class:`FrameRecords` holds them in memory until
:meth:`FrameRecords.spill_to` names a folder (before the first frame); from then on every column is appended to
a file of its own in blocks of :data:`BLOCK` records, so memory stays flat however long the stream (``keyshot
video`` spills into its run folder's staging). Either way the columns read back bit for bit the same.

Files (raw native-endian arrays, no header): ``t_ns.i8``, ``motion.f8`` (4 per analysed frame), ``confidence.f8``,
``flag.i2`` (0: no flag, else 1 + the index in :attr:`FrameRecords.flag_names`), ``mean_similarity.f8``,
``consistency.f8``, ``histograms.f2``, ``sharpness.f8`` (variance of the Laplacian), ``kind.i1`` (the frame kinds), and the scene rows' values ``scene_rows.f4`` with their lengths
``scene_rows.i4``.
"""
from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import InputError
from .transitions import FRAME_KINDS

BLOCK = 256
"""Records buffered in memory per column before a spilled column appends them to its file."""
RECORDS_DIR = ".records"
"""The folder ``keyshot video`` spills into, inside its staging folder while the pass runs."""


class Column:
    """One record per frame, appended to a list or, once spilled, to a file in blocks of :data:`BLOCK`.

    Shape: every record ``shape`` of ``dtype``; :meth:`array` ``(len, *shape)``.
    """

    def __init__(self, dtype, shape: tuple[int, ...] = ()):
        self.dtype = np.dtype(dtype)
        self.shape = tuple(shape)
        self._buffer: list = []
        self._path: Path | None = None
        self._file = None
        self._written = 0

    def spill_to(self, path: Path) -> None:
        if len(self):
            raise InputError(f"{path}: records can be spilled only before the first one")
        self._path = Path(path)
        self._file = open(self._path, "wb")

    def append(self, value) -> None:
        self._buffer.append(value)
        if self._file is not None and len(self._buffer) >= BLOCK:
            self._flush()

    def __len__(self) -> int:
        return self._written + len(self._buffer)

    @property
    def held(self) -> int:
        """Records held in memory."""
        return len(self._buffer)

    def _block(self, values: list) -> np.ndarray:
        return np.asarray(values, dtype=self.dtype).reshape((len(values),) + self.shape)

    def _flush(self) -> None:
        if self._buffer:
            self._block(self._buffer).tofile(self._file)
            self._written += len(self._buffer)
            self._buffer.clear()

    def array(self) -> np.ndarray:
        """Every record. Shape: ``(len, *shape)``."""
        if self._path is None:
            return self._block(self._buffer)
        if self._file is not None:
            self._flush()
            self._file.flush()
        return np.fromfile(self._path, self.dtype).reshape((-1,) + self.shape)

    def close(self) -> None:
        """Write what is buffered and close the file (a spilled column can still be read afterwards)."""
        if self._file is not None:
            self._flush()
            self._file.close()
            self._file = None


class SceneRows:
    """Per-frame float32 rows of growing length (a frame's similarity to the key models that exist): a list, or
    once spilled, their lengths in a :class:`Column` and their values appended to a file. Supports ``append``,
    ``len`` and iteration in order, what :class:`~keyshot_torch.keyshot.scene_model.SceneModels` needs of its
    ``rows``."""

    CHUNK = 4096
    """Rows read back at once."""

    def __init__(self):
        self._rows: list[np.ndarray] = []  # in memory: every row; spilled: the rows not yet written
        self._lengths = Column(np.int32)
        self._path: Path | None = None
        self._file = None

    def spill_to(self, folder: Path) -> None:
        if len(self):
            raise InputError(f"{folder}: records can be spilled only before the first one")
        self._lengths.spill_to(Path(folder) / "scene_rows.i4")
        self._path = Path(folder) / "scene_rows.f4"
        self._file = open(self._path, "wb")

    def append(self, row: np.ndarray) -> None:
        row = np.asarray(row, np.float32)
        self._rows.append(row)
        if self._path is not None:
            self._lengths.append(len(row))
            if len(self._rows) >= BLOCK:
                self._flush()

    def _flush(self) -> None:
        if self._file is not None and self._rows:
            np.concatenate(self._rows).tofile(self._file)
            self._rows.clear()

    def __len__(self) -> int:
        return len(self._lengths) if self._path is not None else len(self._rows)

    @property
    def held(self) -> int:
        return len(self._rows)

    def __iter__(self) -> Iterator[np.ndarray]:
        if self._path is None:
            yield from self._rows
            return
        self._flush()
        if self._file is not None:
            self._file.flush()
        lengths = self._lengths.array()
        offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
        for lo in range(0, len(lengths), self.CHUNK):
            hi = min(lo + self.CHUNK, len(lengths))
            values = np.fromfile(self._path, np.float32, count=int(offsets[hi] - offsets[lo]),
                                 offset=int(offsets[lo]) * 4)
            yield from np.split(values, offsets[lo + 1:hi] - offsets[lo])

    def close(self) -> None:
        self._lengths.close()
        if self._file is not None:
            self._flush()
            self._file.close()
            self._file = None


class FrameRecords:
    """The per-frame records of a key-shot pipeline (see the module docstring).

    Args:
        histogram_shape: ``(rows, columns, bins)`` of the scene histograms.

    Attributes:
        t_ns: every frame's time; motion, confidence, flag, mean_similarity, histograms: per analysed frame;
        consistency: per analysed frame, as the stack gives it; scene_rows: :class:`SceneRows`;
        flag_names: the motion flags seen, in order of first appearance; last_t_ns; last_analysed: the last
        analysed frame's ``(mean_similarity, confidence, flag)``.
    """

    FILES = {"t_ns": "t_ns.i8", "motion": "motion.f8", "confidence": "confidence.f8", "flag": "flag.i2",
             "mean_similarity": "mean_similarity.f8", "consistency": "consistency.f8",
             "histograms": "histograms.f2", "sharpness": "sharpness.f8", "kind": "kind.i1"}

    def __init__(self, histogram_shape: tuple[int, int, int]):
        self.t_ns = Column(np.int64)
        self.motion = Column(np.float64, (4,))
        self.confidence = Column(np.float64)
        self.flag = Column(np.int16)
        self.mean_similarity = Column(np.float64)
        self.consistency = Column(np.float64)
        self.histograms = Column(np.float16, tuple(histogram_shape))
        self.sharpness = Column(np.float64)
        self.kind = Column(np.int8)
        self.scene_rows = SceneRows()
        self.flag_names: list[str] = []
        self.last_t_ns: int | None = None
        self.last_analysed: tuple[float, float, str | None] | None = None
        self.folder: Path | None = None

    def _columns(self) -> dict[str, Column]:
        return {name: getattr(self, name) for name in self.FILES}

    def spill_to(self, folder: str | Path) -> None:
        """From now on append every record to a file in ``folder`` (created); only before the first frame."""
        if self.frames:
            raise InputError(f"{folder}: the pipeline's records can be spilled only before its first frame")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for name, column in self._columns().items():
            column.spill_to(folder / self.FILES[name])
        self.scene_rows.spill_to(folder)
        self.folder = folder

    @property
    def frames(self) -> int:
        return len(self.t_ns)

    @property
    def analysed(self) -> int:
        return len(self.motion)

    @property
    def held(self) -> int:
        """Per-frame records held in memory (bounded by :data:`BLOCK` per column once spilled)."""
        return sum(c.held for c in self._columns().values()) + self.scene_rows.held

    def add_frame(self, t_ns: int) -> None:
        self.t_ns.append(int(t_ns))
        self.last_t_ns = int(t_ns)

    def add_analysed(self, motion: tuple[float, float, float, float], confidence: float, flag: str | None,
                     mean_similarity: float, histogram: np.ndarray) -> None:
        """One analysed frame's records. Shape: histogram ``(rows, columns, bins)`` (stored as float16)."""
        if flag is not None and flag not in self.flag_names:
            self.flag_names.append(flag)
        self.motion.append(motion)
        self.confidence.append(confidence)
        self.flag.append(0 if flag is None else 1 + self.flag_names.index(flag))
        self.mean_similarity.append(mean_similarity)
        self.histograms.append(np.asarray(histogram, np.float16))
        self.last_analysed = (mean_similarity, confidence, flag)

    def add_consistency(self, value: float) -> None:
        self.consistency.append(value)

    def add_sharpness(self, value: float) -> None:
        self.sharpness.append(value)

    def add_kind(self, kind: str) -> None:
        """An analysed frame's kind (its index in :data:`~keyshot_torch.keyshot.transitions.FRAME_KINDS`), in frame
        order once its label is final."""
        self.kind.append(FRAME_KINDS.index(kind))

    def kinds(self) -> tuple[str, ...]:
        """Every labelled analysed frame's kind."""
        return tuple(FRAME_KINDS[code] for code in self.kind.array().tolist())

    def flags(self) -> tuple[str | None, ...]:
        """Every analysed frame's motion flag."""
        names = (None, *self.flag_names)
        return tuple(names[code] for code in self.flag.array().tolist())

    def close(self) -> None:
        """Close the files of spilled records (they stay readable until their folder is removed)."""
        for column in self._columns().values():
            column.close()
        self.scene_rows.close()


@contextmanager
def spilled_records(pipeline, folder: Path):
    """For the block, the pipeline's per-frame records go to files in ``folder`` as they are made (when it has
    :meth:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline.spill_to`); then they are closed and the folder
    removed, so take the result inside the block."""
    spill = getattr(pipeline, "spill_to", None)
    if spill is None:
        yield
        return
    spill(folder)
    try:
        yield
    finally:
        pipeline.close()
        shutil.rmtree(folder, ignore_errors=True)
