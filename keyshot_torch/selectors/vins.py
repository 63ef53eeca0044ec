"""VINS-Mono's key-frame rule (``FeatureManager::addFeatureCheckParallax``).

A frame is a key-frame when fewer than ``min_tracked`` (20) of its features were tracked from the previous frame
(reason ``vins_tracking``), when it shares no feature with the last key-frame (``vins_no_common``), or when the
mean parallax of the features seen in both the last key-frame and this frame is at least ``min_parallax_px``
(10 px at focal length 460, VINS-Mono's ``MIN_PARALLAX = 10 / FOCAL_LENGTH``), scaled to the actual focal length
``focal_px`` (reason ``vins_parallax``). VINS-Mono keeps a non-key frame only until the next one arrives, so its
"second newest frame" parallax is the parallax between the last key-frame and the current frame, as here.

Rotation compensation (``rotation``): the last key-frame's pixel is turned into a bearing (pinhole with
``focal_px`` and ``principal_point_px``, default the image centre), rotated by the camera rotation between the two
frames and re-projected; the parallax is the distance to the current pixel. The rotation comes from
``T_world_cam`` of both frames (``"pose"``), or from integrating the gyro samples since the key-frame and turning
them into the camera frame with ``rotation_cam_imu`` (``"gyro"``; bias is not removed), or is not applied
(``"none"``; the released VINS-Mono code compensates nothing: its ``p_i_comp = p_i``). ``"auto"`` takes the pose
when both frames have one, else the gyro when samples arrived, else none.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError
from ..geometry import so3_exp
from ..types import Decision, FrameObservation
from .base import FIRST, Selector, keyframe, non_key

IDENTITY_9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class VinsConfig:
    """Settings of :class:`VinsSelector`; ``rotation_cam_imu`` is the row-major 3x3 rotation from the IMU frame
    into the camera frame (used only by gyro compensation)."""

    min_parallax_px: float = 10.0
    focal_px: float = 460.0
    min_tracked: int = 20
    principal_point_px: tuple[float, float] | None = None
    rotation: Literal["auto", "pose", "gyro", "none"] = "auto"
    rotation_cam_imu: tuple[float, ...] = IDENTITY_9

    def __post_init__(self):
        if not (self.min_parallax_px > 0 and self.focal_px > 0 and self.min_tracked >= 0):
            raise InputError("VinsConfig: expected min_parallax_px > 0, focal_px > 0 and min_tracked >= 0")
        if len(self.rotation_cam_imu) != 9:
            raise InputError(f"VinsConfig.rotation_cam_imu: expected 9 values, got {len(self.rotation_cam_imu)}")

    @property
    def threshold_px(self) -> float:
        """The parallax threshold in pixels at ``focal_px``."""
        return self.min_parallax_px * self.focal_px / 460.0


class VinsSelector(Selector):
    """VINS-Mono's parallax rule (module docstring). Latency 0."""

    name = "vins"
    stats_keys = ("tracked", "common", "parallax_px", "threshold_px", "compensation")

    def __init__(self, config: VinsConfig | None = None):
        super().__init__()
        self.config = config or VinsConfig()
        self._R_cam_imu = np.asarray(self.config.rotation_cam_imu, dtype=float).reshape(3, 3)
        self.reset()

    def reset(self) -> None:
        self._key_ids = np.zeros(0, dtype=np.int64)
        self._key_uv = np.zeros((0, 2))
        self._key_R_world_cam: np.ndarray | None = None
        self._R_imukey_imu = np.eye(3)
        self._last_gyro_t_ns: int | None = None
        self._gyro_seen = False
        self._previous_ids: np.ndarray | None = None
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        ids, first = np.unique(obs.point_ids, return_index=True)
        uv = np.asarray(obs.uv, dtype=float)[first]
        finite = np.isfinite(uv).all(axis=1)
        ids, uv = ids[finite], uv[finite]
        if self._previous_ids is None:
            self._integrate_gyro(obs)
            self._record(tracked=len(ids), common=0, parallax_px=float("nan"),
                         threshold_px=self.config.threshold_px, compensation="none")
            self._make_key(obs, ids, uv)
            return [keyframe(obs, FIRST)]
        self._integrate_gyro(obs)
        tracked = int(np.isin(ids, self._previous_ids, assume_unique=True).sum())
        self._previous_ids = ids
        common_key, common_cur = _match(self._key_ids, ids)
        parallax, compensation = self._parallax(obs, self._key_uv[common_key], uv[common_cur])
        threshold = self.config.threshold_px
        self._record(tracked=tracked, common=len(common_cur), parallax_px=parallax, threshold_px=threshold,
                     compensation=compensation)
        if tracked < self.config.min_tracked:
            reason = "vins_tracking"
        elif len(common_cur) == 0:
            reason = "vins_no_common"
        elif parallax >= threshold:
            reason = "vins_parallax"
        else:
            return [non_key(obs)]
        self._make_key(obs, ids, uv)
        return [keyframe(obs, reason)]

    def _make_key(self, obs: FrameObservation, ids: np.ndarray, uv: np.ndarray) -> None:
        self._key_ids, self._key_uv, self._previous_ids = ids, uv, ids
        self._key_R_world_cam = None if obs.T_world_cam is None else np.asarray(obs.T_world_cam)[:3, :3].copy()
        self._R_imukey_imu = np.eye(3)
        self._gyro_seen = False

    def _integrate_gyro(self, obs: FrameObservation) -> None:
        imu = obs.imu
        if len(imu) == 0:
            return
        t = np.concatenate([[self._last_gyro_t_ns if self._last_gyro_t_ns is not None else imu.t_ns[0]],
                            imu.t_ns])
        for dt_ns, omega in zip(np.diff(t), imu.gyro_rad_s):
            self._R_imukey_imu = self._R_imukey_imu @ so3_exp(np.asarray(omega, dtype=float) * dt_ns * 1e-9)
        self._last_gyro_t_ns = int(imu.t_ns[-1])
        self._gyro_seen = True

    def _rotation_cam_key(self, obs: FrameObservation) -> tuple[np.ndarray | None, str]:
        """``R_cam_camkey`` (maps directions in the key-frame camera into the current camera) and its source."""
        mode = self.config.rotation
        have_pose = obs.T_world_cam is not None and self._key_R_world_cam is not None
        if mode in ("auto", "pose") and have_pose:
            return np.asarray(obs.T_world_cam)[:3, :3].T @ self._key_R_world_cam, "pose"
        if mode in ("auto", "gyro") and self._gyro_seen:
            return (self._R_cam_imu @ self._R_imukey_imu @ self._R_cam_imu.T).T, "gyro"
        if mode in ("pose", "gyro"):
            raise InputError(f"selector {self.name}: rotation={mode!r} but frame {obs.index} has no "
                             f"{'T_world_cam' if mode == 'pose' else 'IMU samples'} for it or its key-frame")
        return None, "none"

    def _parallax(self, obs: FrameObservation, uv_key: np.ndarray, uv_cur: np.ndarray) -> tuple[float, str]:
        """Mean distance between the current pixels and the rotation-compensated key-frame pixels."""
        if len(uv_cur) == 0:
            return float("nan"), "none"
        R, source = self._rotation_cam_key(obs)
        predicted = uv_key
        if R is not None:
            f = self.config.focal_px
            c = np.asarray(self.config.principal_point_px if self.config.principal_point_px is not None
                           else (obs.image_size[0] / 2, obs.image_size[1] / 2), dtype=float)
            bearings = np.column_stack([(uv_key - c) / f, np.ones(len(uv_key))]) @ R.T
            ahead = bearings[:, 2] > 1e-6
            predicted = uv_key.copy()
            predicted[ahead] = f * bearings[ahead, :2] / bearings[ahead, 2:3] + c
        return float(np.linalg.norm(uv_cur - predicted, axis=1).mean()), source


def _match(key_ids: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices into both sorted unique id arrays of the ids they share."""
    _, in_key, in_cur = np.intersect1d(key_ids, ids, assume_unique=True, return_indices=True)
    return in_key, in_cur
