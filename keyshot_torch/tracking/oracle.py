"""The oracle front end: ground-truth observations from a synthetic world.

It hands every selector exactly what a perfect tracker with a perfect map would see: the visible landmarks'
persistent ids, pixel positions, world positions and surface normals, stereo depth, the ground-truth pose and the
IMU. Pixel and depth noise can be added to study robustness.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..config import Seed
from ..errors import InputError
from ..synth.world import SyntheticSequence
from ..types import FrameObservation


@dataclass(frozen=True)
class OracleConfig:
    """Noise added to the ground truth; ``seed`` makes it repeatable."""

    pixel_noise_px: float = 0.0
    depth_noise_rel: float = 0.0
    with_images: bool = False
    seed: Seed = 0


def _pose_at(sequence: SyntheticSequence, t_ns: np.ndarray) -> np.ndarray:
    """Ground-truth ``T_world_body`` at the frame times (the generator writes them on the same grid)."""
    gt = sequence.euroc.groundtruth
    if gt is None:
        raise InputError(f"{sequence.root}: the oracle front end needs state_groundtruth_estimate0")
    index = np.searchsorted(gt.t_ns, t_ns)
    if np.any(index >= len(gt)) or np.any(gt.t_ns[np.minimum(index, len(gt) - 1)] != t_ns):
        raise InputError(f"{sequence.root}: ground truth has no pose at some cam0 timestamps")
    return gt.poses[index]


def oracle_observations(sequence: SyntheticSequence, config: OracleConfig = OracleConfig(),
                        start: int = 0, stop: int | None = None) -> Iterator[FrameObservation]:
    """One :class:`FrameObservation` per cam0 frame ``start <= index < stop``."""
    euroc = sequence.euroc
    cam = euroc.cam0
    rng = np.random.default_rng(config.seed)
    stop = len(euroc) if stop is None else min(stop, len(euroc))
    T_world_cam = _pose_at(sequence, euroc.cam0_t_ns[start:stop]) @ cam.T_body_cam
    landmarks = sequence.landmarks
    baseline = euroc.rig.baseline_m if euroc.rig is not None else 0.0
    frames = euroc.cam0_frames(start, stop, gray=True) if config.with_images else None
    for k, index in enumerate(range(start, stop)):
        seen = sequence.observations(index)
        uv = seen.uv + rng.normal(0.0, config.pixel_noise_px, seen.uv.shape) if config.pixel_noise_px else seen.uv
        depth = None
        if baseline > 0:
            depth = seen.depth * (1 + rng.normal(0.0, config.depth_noise_rel, seen.depth.shape)) \
                if config.depth_noise_rel else seen.depth
        frame = next(frames) if frames is not None else None
        yield FrameObservation(
            index=index, t_ns=int(euroc.cam0_t_ns[index]), image_size=(cam.width, cam.height),
            point_ids=seen.ids, uv=uv, positions_xyz=landmarks.positions_xyz[seen.ids],
            normals_xyz=landmarks.normals_xyz[seen.ids], depth_m=depth, T_world_cam=T_world_cam[k],
            imu=euroc.imu_before(index), baseline_m=baseline,
            image=frame.image if frame is not None else None)
