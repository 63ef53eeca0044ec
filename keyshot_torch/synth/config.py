"""Configuration of the synthetic world. Defaults live here and nowhere else.

Each class checks its own ranges when built (:func:`_need`); what needs the scene (script item ids) or the
data (a EuRoC ground-truth file) is checked when the world is generated.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import Seed
from ..errors import InputError


def _need(config, checks: list[tuple[str, bool, str]]) -> None:
    """Raise :class:`InputError` naming the first field whose check fails: ``(field, ok, expected)``."""
    for name, ok, expected in checks:
        if not ok:
            raise InputError(f"{name}: expected {expected}, got {getattr(config, name)!r}")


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

    def __post_init__(self):
        _need(self, [("width", self.width >= 8, "an image width >= 8 pixels"),
                     ("height", self.height >= 8, "an image height >= 8 pixels"),
                     ("fx", self.fx > 0, "a focal length > 0 pixels"), ("fy", self.fy > 0, "a focal length > 0 pixels"),
                     ("baseline_m", self.baseline_m > 0, "a stereo baseline > 0 m"),
                     ("fps", self.fps > 0, "a frame rate > 0")])


@dataclass(frozen=True)
class SceneConfig:
    """A room of textured quads with boxes and distinct items on the floor."""

    room_size_m: tuple[float, float, float] = (9.0, 7.0, 3.0)
    n_items: int = 3
    n_boxes: int = 4
    texture_px: int = 256
    landmarks_per_m2: float = 40.0
    max_landmarks: int = 60000
    # Share of every room surface's texture painted plain (smooth, low contrast): the low-texture walls.
    plain_share: float = 0.0
    # Image files (png, jpg, bmp) or folders of them; when given, room and box surfaces are cut from these
    # photographs instead of the procedural textures (synth/photo_textures.py).
    photo_textures: tuple[str, ...] = ()

    def __post_init__(self):
        _need(self, [("room_size_m", len(self.room_size_m) == 3 and min(self.room_size_m) > 0.5,
                      "three room sizes > 0.5 m"),
                     ("n_items", self.n_items >= 0, "a count >= 0"), ("n_boxes", self.n_boxes >= 0, "a count >= 0"),
                     ("texture_px", self.texture_px >= 8, "a texture size >= 8 pixels"),
                     ("landmarks_per_m2", self.landmarks_per_m2 > 0, "a density > 0"),
                     ("max_landmarks", self.max_landmarks >= 1, "a count >= 1"),
                     ("plain_share", 0.0 <= self.plain_share < 1.0, "a share in [0, 1)")])


@dataclass(frozen=True)
class RenderConfig:
    """Image formation effects applied on top of the ray-cast (image values in [0, 1]).

    Noise: ``noise_std`` is the read noise, ``shot_noise`` the shot-noise variance per unit of signal (the
    pixel's std is ``sqrt(noise_std**2 + shot_noise * value)``). Blur: ``motion_blur_samples`` sub-poses of
    the true trajectory spread over ``exposure_time_s`` centred on the frame time (0 s: no blur). Exposure:
    ``exposure_jitter`` a white log-gain per frame; ``gain_drift_std`` the stationary std of a smooth log-gain
    (auto-exposure drift, an Ornstein-Uhlenbeck process of correlation time ``gain_drift_time_s``). Light:
    ``lamp_spacing_m`` > 0 hangs lamps on a grid under the ceiling; the light falls off from ``1`` under a lamp
    to ``ambient_light`` far from all, ``1 / (1 + (d / lamp_radius_m)^2)`` (0 m: even light).
    """

    shading: bool = True
    noise_std: float = 0.01
    shot_noise: float = 0.0
    motion_blur_samples: int = 1
    exposure_time_s: float = 0.0
    exposure_jitter: float = 0.0
    gain_drift_std: float = 0.0
    gain_drift_time_s: float = 3.0
    lamp_spacing_m: float = 0.0
    lamp_radius_m: float = 2.0
    ambient_light: float = 0.3

    def __post_init__(self):
        _need(self, [("noise_std", self.noise_std >= 0, "a standard deviation >= 0"),
                     ("shot_noise", self.shot_noise >= 0, "a variance per unit signal >= 0"),
                     ("motion_blur_samples", self.motion_blur_samples >= 1, "a count >= 1"),
                     ("exposure_time_s", 0 <= self.exposure_time_s < 1.0, "an exposure time in [0, 1) s"),
                     ("exposure_jitter", self.exposure_jitter >= 0, "a value >= 0"),
                     ("gain_drift_std", self.gain_drift_std >= 0, "a standard deviation >= 0"),
                     ("gain_drift_time_s", self.gain_drift_time_s > 0, "a correlation time > 0 s"),
                     ("lamp_spacing_m", self.lamp_spacing_m >= 0, "a spacing >= 0 m (0: even light)"),
                     ("lamp_radius_m", self.lamp_radius_m > 0, "a radius > 0 m"),
                     ("ambient_light", 0 <= self.ambient_light <= 1, "a light level in [0, 1]")])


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

    def __post_init__(self):
        _need(self, [("orbit_radius_m", self.orbit_radius_m > 0, "a radius > 0 m"),
                     ("camera_height_m", self.camera_height_m > 0, "a height > 0 m"),
                     ("shake_deg", self.shake_deg >= 0, "an amplitude >= 0"),
                     ("shake_m", self.shake_m >= 0, "an amplitude >= 0")])


@dataclass(frozen=True)
class EurocPlaybackConfig:
    """Playback of a real EuRoC ground-truth trajectory (TUM layout, body frame) inside a room."""

    groundtruth: str = "../shared/data/euroc_gt/MH_01_easy.txt"
    start_s: float = 0.0
    duration_s: float = 60.0
    room_margin_m: float = 2.5

    def __post_init__(self):
        _need(self, [("start_s", self.start_s >= 0, "a time >= 0 s"),
                     ("duration_s", self.duration_s > 0, "a duration > 0 s"),
                     ("room_margin_m", self.room_margin_m >= 0, "a margin >= 0 m")])


@dataclass(frozen=True)
class ImuSynthConfig:
    """IMU synthesis; densities are EuRoC's (ADIS16448) sensor.yaml values."""

    enabled: bool = True
    rate_hz: float = 200.0
    gyroscope_noise_density: float = 1.6968e-04
    gyroscope_random_walk: float = 1.9393e-05
    accelerometer_noise_density: float = 2.0e-3
    accelerometer_random_walk: float = 3.0e-3

    def __post_init__(self):
        _need(self, [("rate_hz", self.rate_hz > 0, "a rate > 0")] + [
            (name, getattr(self, name) >= 0, "a noise density >= 0")
            for name in ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
                         "accelerometer_random_walk")])


@dataclass(frozen=True)
class SynthConfig:
    """Everything ``keyshot synth`` needs; ``frames`` (if set) cuts the sequence to its first N frames.

    ``seed`` makes the world (scene, trajectory, landmarks) and, unless ``noise_seed`` is set, the sensor noise
    (image noise, exposure gains, IMU noise and biases); with ``noise_seed`` the same world is recorded with
    other noise.
    """

    trajectory: Literal["handheld", "euroc"] = "handheld"
    seed: Seed = 0
    noise_seed: Seed | None = None
    frames: int | None = None
    rig: RigConfig = field(default_factory=RigConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    handheld: HandheldConfig = field(default_factory=HandheldConfig)
    euroc: EurocPlaybackConfig = field(default_factory=EurocPlaybackConfig)
    imu: ImuSynthConfig = field(default_factory=ImuSynthConfig)

    def __post_init__(self):
        _need(self, [("frames", self.frames is None or self.frames >= 1, "a frame count >= 1 or null")])
