"""Reader of a folder written by ``keyshot synth`` (layout in :mod:`keyshot_torch.synth.generate`).

The EuRoC part is read by :class:`~keyshot_torch.sources.euroc.EurocSequence`; this adds the ground truth
that only a synthetic world has: labels, the landmark map and per-frame landmark observations.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ..sources.euroc import EurocSequence

LABEL_KEYS = ("frames", "fps", "segments", "revisits")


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


def read_labels(path: str | Path) -> dict:
    """Read and check ``labels.json``: the keys other tools rely on, segments covering every frame in order."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: labels file not found")
    try:
        labels = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"invalid JSON ({exc.msg})", exc.lineno) from None
    missing = [k for k in LABEL_KEYS if k not in labels]
    if missing:
        raise FormatError(path, f"missing key(s) {', '.join(missing)}")
    expected_start = 0
    for i, seg in enumerate(labels["segments"]):
        if seg.get("start") != expected_start or seg.get("end", -1) < seg["start"]:
            raise FormatError(path, f"segments[{i}]: expected start {expected_start} and end >= start, got {seg}")
        expected_start = seg["end"] + 1
    if expected_start != labels["frames"]:
        raise FormatError(path, f"segments cover {expected_start} frames, expected {labels['frames']}")
    return labels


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
        path = self.root / "landmarks.csv"
        if not path.is_file():
            raise InputError(f"{path}: landmark map not found")
        rows = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
        if rows.shape[1] != 8:
            raise FormatError(path, f"expected 8 columns, got {rows.shape[1]}")
        ids = rows[:, 0].astype(np.int64)
        if not np.array_equal(ids, np.arange(len(ids))):
            raise FormatError(path, "landmark ids must be 0..N-1 in order")
        return LandmarkMap(ids, rows[:, 1:4], rows[:, 4:7], rows[:, 7].astype(np.int64))

    @cached_property
    def _observations(self) -> dict:
        path = self.root / "observations.npz"
        if not path.is_file():
            raise InputError(f"{path}: landmark observations not found")
        with np.load(path) as data:
            obs = {k: data[k] for k in ("frame_index", "landmark_id", "u", "v", "depth")}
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
