"""Reader of a folder written by ``keyshot synth`` (layout in :mod:`keyshot_torch.synth.generate`).

The EuRoC part is read by :class:`~keyshot_torch.sources.euroc.EurocSequence`; this adds the ground truth
that only a synthetic world has: labels, the landmark map and per-frame landmark observations.
"""
from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ..sources import csvio
from ..sources.euroc import EurocSequence
from ..sources.labels import read_labels

LANDMARK_COLUMNS = ["x", "y", "z", "nx", "ny", "nz"]
NORMAL_TOLERANCE = 1e-3
OBSERVATION_KEYS = ("frame_index", "landmark_id", "u", "v", "depth")


@dataclass(frozen=True)
class LandmarkMap:
    """Shape: ids ``(N,)`` int64, positions_xyz ``(N, 3)``, normals_xyz ``(N, 3)`` (world frame)."""

    ids: np.ndarray
    positions_xyz: np.ndarray
    normals_xyz: np.ndarray
    quad_index: np.ndarray


@dataclass(frozen=True)
class FrameLandmarks:
    """The landmarks visible in one cam0 frame. Shape: ids ``(K,)``, uv ``(K, 2)`` pixels, depth ``(K,)`` m."""

    ids: np.ndarray
    uv: np.ndarray
    depth: np.ndarray


def _check_observations(path: Path, obs: dict, frames: int, landmarks: int) -> None:
    """Raise :class:`FormatError` unless the arrays are 1-D of one length, frame indices integers sorted in
    ``0..frames-1``, landmark ids integers in ``0..landmarks-1``, pixels finite and depths finite and > 0."""
    lengths = {k: v.shape for k, v in obs.items()}
    if any(len(shape) != 1 for shape in lengths.values()) or len({shape[0] for shape in lengths.values()}) != 1:
        raise FormatError(path, f"expected 1-D arrays of one length, got shapes {lengths}")
    for key, count, what in (("frame_index", frames, "frame"), ("landmark_id", landmarks, "landmark")):
        values = obs[key]
        if values.dtype.kind not in "iu":
            raise FormatError(path, f"{key}: expected integers, got {values.dtype}")
        if len(values) and (values.min() < 0 or values.max() >= count):
            raise FormatError(path, f"{key}: expected {what} indices in 0..{count - 1}, got "
                                    f"{values.min()}..{values.max()}")
    if np.any(np.diff(obs["frame_index"]) < 0):
        raise FormatError(path, "frame_index: expected the observations sorted by frame")
    for key in ("u", "v", "depth"):
        values = obs[key]
        if values.dtype.kind != "f" or not np.all(np.isfinite(values)):
            raise FormatError(path, f"{key}: expected finite floating-point values")
    if np.any(obs["depth"] <= 0):
        raise FormatError(path, "depth: expected depths > 0")


class SyntheticSequence:
    """A generated world: ``euroc`` (the images, IMU, ground truth), ``labels``, ``landmarks``, observations."""

    def __init__(self, path: str | Path):
        self.root = Path(path)
        if not (self.root / "labels.json").is_file():
            raise InputError(f"{self.root}: not a synthetic world folder (no labels.json)")
        self.euroc = EurocSequence(self.root)
        self.labels = read_labels(self.root / "labels.json")

    @cached_property
    def landmarks(self) -> LandmarkMap:
        """``landmarks.csv``: ids 0..N-1 in order, finite positions, unit normals, quad indices >= 0."""
        path = self.root / "landmarks.csv"
        if not path.is_file():
            raise InputError(f"{path}: landmark map not found")
        rows = csvio.read_rows(path, widths=8)
        lines = np.array([line for line, _ in rows], dtype=int)
        ids = csvio.int_column(path, rows, 0, "id")
        values = csvio.float_columns(path, rows, 1, 6, LANDMARK_COLUMNS)
        quad_index = csvio.int_column(path, rows, 7, "quad_index")
        bad = np.flatnonzero(ids != np.arange(len(ids)))
        if len(bad):
            raise FormatError(path, f"id: expected {bad[0]} (ids 0..N-1 in order), got {ids[bad[0]]}", lines[bad[0]])
        bad = np.flatnonzero(np.abs(np.linalg.norm(values[:, 3:], axis=1) - 1) > NORMAL_TOLERANCE)
        if len(bad):
            raise FormatError(path, "nx, ny, nz: expected a unit normal", lines[bad[0]])
        bad = np.flatnonzero(quad_index < 0)
        if len(bad):
            raise FormatError(path, f"quad_index: expected an index >= 0, got {quad_index[bad[0]]}", lines[bad[0]])
        return LandmarkMap(ids, values[:, :3].copy(), values[:, 3:].copy(), quad_index)

    @cached_property
    def _observations(self) -> dict:
        path = self.root / "observations.npz"
        if not path.is_file():
            raise InputError(f"{path}: landmark observations not found")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in OBSERVATION_KEYS if k not in data.files]
                if missing:
                    raise FormatError(path, f"missing array(s) {', '.join(missing)}; expected "
                                            f"{', '.join(OBSERVATION_KEYS)}")
                obs = {k: np.asarray(data[k]) for k in OBSERVATION_KEYS}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise FormatError(path, f"not a readable .npz ({type(exc).__name__}: {exc})") from None
        _check_observations(path, obs, self.labels["frames"], len(self.landmarks.ids))
        bounds = np.searchsorted(obs["frame_index"], np.arange(self.labels["frames"] + 1))
        return dict(obs, bounds=bounds)

    def observations(self, frame_index: int) -> FrameLandmarks:
        """The landmarks visible in cam0 frame ``frame_index`` (occlusion-tested at generation)."""
        if not 0 <= frame_index < self.labels["frames"]:
            raise InputError(f"frame {frame_index} outside 0..{self.labels['frames'] - 1}")
        obs = self._observations
        sl = slice(obs["bounds"][frame_index], obs["bounds"][frame_index + 1])
        return FrameLandmarks(obs["landmark_id"][sl], np.column_stack([obs["u"][sl], obs["v"][sl]]),
                              obs["depth"][sl])

    def scene(self):
        from .scene import Scene

        return Scene.load(self.root / "world")

    def summary(self) -> dict:
        summary = self.euroc.summary()
        summary.update(segments=len(self.labels["segments"]), revisits=len(self.labels["revisits"]),
                       landmarks=len(self.landmarks.ids))
        return summary
