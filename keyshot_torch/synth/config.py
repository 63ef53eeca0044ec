"""Configuration of the synthetic world. Defaults live here and nowhere else."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import Seed


@dataclass(frozen=True)
class RigConfig:
    """The rendered camera(s). ``stereo`` adds a rectified right camera ``baseline_m`` to the right."""

    stereo: bool = False
    width: int = 512
    height: int = 384
    fx: float = 400.0
    fy: float = 400.0
    cx: float = 255.5
    cy: float = 191.5
    baseline_m: float = 0.11
    fps: float = 10.0
    color: bool = True
    # Body (IMU) -> cam0. "identity" (the camera is the body) or "euroc" (EuRoC cam0's T_BS).
    body_cam: Literal["identity", "euroc"] = "identity"


@dataclass(frozen=True)
class SceneConfig:
    """A room of textured quads with boxes and distinct items on the floor."""

    room_size_m: tuple[float, float, float] = (9.0, 7.0, 3.0)
    n_items: int = 3
    n_boxes: int = 4
    texture_px: int = 256
    landmarks_per_m2: float = 40.0
    max_landmarks: int = 60000


@dataclass(frozen=True)
class RenderConfig:
    """Image formation effects applied on top of the ray-cast."""

    shading: bool = True
    noise_std: float = 0.01
    motion_blur_samples: int = 1
    exposure_jitter: float = 0.0


@dataclass(frozen=True)
class HandheldConfig:
    """A scripted hand-held investigation.

    ``script`` is a sequence of steps ``"kind:item:seconds"`` (item ``-`` for none); kinds are
    ``orbit``, ``pan``, ``approach``, ``transit`` and ``revisit``. Empty means a default investigation of
    every item in turn followed by a revisit of the first.
    """

    script: tuple[str, ...] = ()
    orbit_radius_m: float = 1.6
    camera_height_m: float = 1.4
    shake_deg: float = 0.6
    shake_m: float = 0.01


@dataclass(frozen=True)
class EurocPlaybackConfig:
    """Playback of a real EuRoC ground-truth trajectory (TUM layout, body frame) inside a room."""

    groundtruth: str = "../shared/data/euroc_gt/MH_01_easy.txt"
    start_s: float = 0.0
    duration_s: float = 60.0
    room_margin_m: float = 2.5


@dataclass(frozen=True)
class ImuSynthConfig:
    """IMU synthesis; densities are EuRoC's (ADIS16448) sensor.yaml values."""

    enabled: bool = True
    rate_hz: float = 200.0
    gyroscope_noise_density: float = 1.6968e-04
    gyroscope_random_walk: float = 1.9393e-05
    accelerometer_noise_density: float = 2.0e-3
    accelerometer_random_walk: float = 3.0e-3


@dataclass(frozen=True)
class SynthConfig:
    """Everything ``keyshot synth`` needs; ``frames`` (if set) cuts the sequence to its first N frames."""

    trajectory: Literal["handheld", "euroc"] = "handheld"
    seed: Seed = 0
    frames: int | None = None
    rig: RigConfig = field(default_factory=RigConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    handheld: HandheldConfig = field(default_factory=HandheldConfig)
    euroc: EurocPlaybackConfig = field(default_factory=EurocPlaybackConfig)
    imu: ImuSynthConfig = field(default_factory=ImuSynthConfig)
