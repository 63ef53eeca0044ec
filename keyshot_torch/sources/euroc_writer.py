"""Writer of real EuRoC ASL folders (``out_dir/mav0/...``), readable by :class:`EurocSequence` and other tools.

The folder is written atomically: everything goes into the sibling ``<out_dir>.tmp-<pid>`` (a
:class:`~keyshot_torch.files.StagedDirectory`, see :attr:`EurocWriter.staging_dir`; extra files such as labels
can be put there too) and is renamed to ``out_dir`` by :meth:`EurocWriter.close`. Leaving a ``with`` block by an exception removes the staging folder
and leaves ``out_dir`` untouched. Floats are written with ``repr`` (shortest exact form), so reading the
folder back gives the very same values.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError, ShapeError
from ..files import StagedDirectory
from ..types import Camera, ImuSamples, Trajectory
from .euroc import GROUNDTRUTH_COLUMNS, GROUNDTRUTH_DIR, IMU_NOISE_KEYS

IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
_UNITS = ["[m]"] * 3 + ["[]"] * 4 + ["[m s^-1]"] * 3 + ["[rad s^-1]"] * 3 + ["[m s^-2]"] * 3
GROUNDTRUTH_HEADER = "#timestamp, " + ", ".join(f"{c} {u}" for c, u in zip(GROUNDTRUTH_COLUMNS, _UNITS))
CAMERA_HEADER = "#timestamp [ns],filename"


def _num(x) -> str:
    """Exact float text that PyYAML also reads as a float (it needs a dot before an exponent)."""
    x = float(x)
    if not np.isfinite(x):
        raise ShapeError(f"cannot write {x!r}: expected a finite number")
    text = repr(x)
    return text.replace("e", ".0e") if "e" in text and "." not in text else text


def _finite(name: str, values: np.ndarray, shape: tuple) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.shape != shape:
        raise ShapeError(f"{name}: expected shape {shape}, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ShapeError(f"{name}: contains NaN or infinity")
    return values


def _matrix_yaml(T: np.ndarray) -> str:
    rows = [", ".join(_num(v) for v in row) for row in _finite("T_BS", T, (4, 4))]
    return ("T_BS:\n  cols: 4\n  rows: 4\n  data: [" + ",\n         ".join(rows) + "]\n")


def camera_yaml(camera: Camera, comment: str = "written by keyshot_torch") -> str:
    """A camera sensor.yaml in the EuRoC layout (with the ``%YAML:1.0`` first line)."""
    return ("%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame.\n"
            f"{_matrix_yaml(camera.T_body_cam)}\n# Camera specific definitions.\n"
            f"rate_hz: {_num(camera.rate_hz)}\nresolution: [{int(camera.width)}, {int(camera.height)}]\n"
            "camera_model: pinhole\n"
            f"intrinsics: [{', '.join(_num(v) for v in (camera.fx, camera.fy, camera.cx, camera.cy))}]"
            " #fu, fv, cu, cv\ndistortion_model: radial-tangential\n"
            f"distortion_coefficients: [{', '.join(_num(v) for v in camera.distortion)}]\n")


def imu_yaml(noise: dict, T_body_imu: np.ndarray, comment: str = "written by keyshot_torch") -> str:
    """imu0/sensor.yaml in the EuRoC layout; ``noise`` holds the four densities and ``rate_hz``."""
    return ("%YAML:1.0\nsensor_type: imu\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame.\n{_matrix_yaml(T_body_imu)}"
            f"rate_hz: {_num(noise['rate_hz'])}\n\n# inertial sensor noise model parameters (static)\n"
            + "".join(f"{key}: {_num(noise[key])}\n" for key in IMU_NOISE_KEYS))


def groundtruth_yaml(comment: str = "written by keyshot_torch") -> str:
    return ("%YAML:1.0\n# General sensor definitions.\nsensor_type: visual-inertial\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame.\n{_matrix_yaml(np.eye(4))}")


def groundtruth_csv_text(traj: Trajectory, velocities_xyz=None, gyro_bias=None, accel_bias=None) -> str:
    """EuRoC ground-truth csv text: 17 columns when any of the extras is given (missing ones as zeros),
    else the first 8 (``t_ns``, position, quaternion wxyz)."""
    n = len(traj)
    columns = [_finite("positions_xyz", traj.positions_xyz, (n, 3)),
               _finite("orientations_quat_wxyz", traj.orientations_quat_wxyz, (n, 4))]
    width = 8
    if any(v is not None for v in (velocities_xyz, gyro_bias, accel_bias)):
        width = 17
        for name, v in (("velocities_xyz", velocities_xyz), ("gyro_bias", gyro_bias), ("accel_bias", accel_bias)):
            columns.append(np.zeros((n, 3)) if v is None else _finite(name, v, (n, 3)))
    values = np.hstack(columns)
    header = ", ".join(GROUNDTRUTH_HEADER.split(", ")[:width])
    rows = [f"{int(t)}," + ",".join(map(_num, row)) for t, row in zip(traj.t_ns, values)]
    return "\n".join([header] + rows) + "\n"


class EurocWriter:
    """Writes a EuRoC ASL folder ``out_dir/mav0`` atomically (see the module docstring).

    Args:
        out_dir: the folder to create; it must not exist or be empty unless ``overwrite`` is set, in which
            case the old folder is replaced at :meth:`close`.
        comment: the ``comment`` written in every sensor.yaml and body.yaml.
        staged: False writes straight into ``out_dir`` (which must be absent or empty), for a caller that
            stages the whole folder itself (e.g. :func:`~keyshot_torch.files.staged_directory`); then
            :meth:`close` renames nothing and :meth:`abort` removes nothing.

    Call :meth:`write_camera` before :meth:`add_image` for that camera. Times must increase per camera.
    """

    def __init__(self, out_dir: str | Path, *, overwrite: bool = False, comment: str = "written by keyshot_torch",
                 staged: bool = True):
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and (not staged or not overwrite) and (
                not self.out_dir.is_dir() or any(self.out_dir.iterdir())):
            raise InputError(f"{self.out_dir}: already exists and is not empty"
                             + (" (pass overwrite=True to replace)" if staged else ""))
        self.staged = staged
        self._staging = StagedDirectory(self.out_dir) if staged else None
        self.staging_dir = self._staging.path if staged else self.out_dir
        self.mav0 = self.staging_dir / "mav0"
        self.mav0.mkdir(parents=True)
        self.comment = comment
        self._cameras: dict[str, Camera] = {}
        self._image_t_ns: dict[str, list[int]] = {}
        self._closed = False
        (self.mav0 / "body.yaml").write_text(f"%YAML:1.0\ncomment: {comment}\n")

    def _check_open(self) -> None:
        if self._closed:
            raise InputError(f"{self.out_dir}: writer already closed")

    def _sensor_dir(self, name: str) -> Path:
        folder = self.mav0 / name
        if folder.exists():
            raise InputError(f"{self.out_dir}: {name} written twice")
        folder.mkdir()
        return folder

    def write_camera(self, name: str, camera: Camera) -> None:
        """Write ``mav0/<name>/sensor.yaml`` and prepare ``<name>/data/``; ``name`` like ``cam0``."""
        self._check_open()
        if not re.fullmatch(r"cam\d+", name):
            raise InputError(f"camera name {name!r}: expected cam0, cam1, ...")
        folder = self._sensor_dir(name)
        (folder / "data").mkdir()
        (folder / "sensor.yaml").write_text(camera_yaml(camera, self.comment))
        self._cameras[name] = camera
        self._image_t_ns[name] = []

    def add_image(self, name: str, t_ns: int, image: np.ndarray) -> None:
        """Write ``mav0/<name>/data/<t_ns>.png``.

        Shape: ``image`` is ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8 of the camera's size.
        """
        self._check_open()
        if name not in self._cameras:
            raise InputError(f"{self.out_dir}: add_image({name!r}) before write_camera({name!r})")
        camera, times = self._cameras[name], self._image_t_ns[name]
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.shape[:2] != (camera.height, camera.width) or (
                image.ndim != 2 and (image.ndim != 3 or image.shape[2] != 3)):
            raise ShapeError(f"{name} image at {t_ns}: expected uint8 ({camera.height}, {camera.width}) or "
                             f"({camera.height}, {camera.width}, 3), got {image.dtype} {image.shape}")
        t_ns = int(t_ns)
        if times and t_ns <= times[-1]:
            raise InputError(f"{name} image at {t_ns}: times must increase (previous {times[-1]})")
        pixels = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        path = self.mav0 / name / "data" / f"{t_ns}.png"
        if not cv2.imwrite(str(path), pixels):
            raise InputError(f"{path}: could not write the image")
        times.append(t_ns)

    def write_imu(self, imu: ImuSamples, noise: dict, T_body_imu: np.ndarray | None = None) -> None:
        """Write ``imu0/data.csv`` and ``imu0/sensor.yaml``.

        Args:
            noise: the four densities (``gyroscope_noise_density``, ...); ``rate_hz`` too, else it is
                measured from the samples' times.
            T_body_imu: ``(4, 4)`` IMU -> body; identity by default (the body is the IMU, as in EuRoC).
        """
        self._check_open()
        missing = [k for k in IMU_NOISE_KEYS if k not in noise]
        if missing:
            raise InputError(f"IMU noise: missing {', '.join(missing)}")
        if np.any(np.diff(imu.t_ns) <= 0):
            raise InputError("IMU samples: times must strictly increase")
        noise = dict(noise)
        if "rate_hz" not in noise:
            if len(imu) < 2:
                raise InputError("IMU noise: give rate_hz (fewer than two samples to measure it from)")
            noise["rate_hz"] = 1e9 / float(np.median(np.diff(imu.t_ns)))
        values = np.hstack([_finite("gyro_rad_s", imu.gyro_rad_s, (len(imu), 3)),
                            _finite("accel_m_s2", imu.accel_m_s2, (len(imu), 3))])
        folder = self._sensor_dir("imu0")
        rows = [f"{int(t)}," + ",".join(map(_num, row)) for t, row in zip(imu.t_ns, values)]
        (folder / "data.csv").write_text("\n".join([IMU_HEADER] + rows) + "\n")
        (folder / "sensor.yaml").write_text(imu_yaml(noise, np.eye(4) if T_body_imu is None else T_body_imu,
                                                     self.comment))

    def write_groundtruth(self, traj: Trajectory, velocities_xyz: np.ndarray, gyro_bias: np.ndarray,
                          accel_bias: np.ndarray) -> None:
        """Write ``state_groundtruth_estimate0`` (the 17-column csv) from body poses ``T_world_body``.

        Shape: ``velocities_xyz``, ``gyro_bias``, ``accel_bias``: ``(N, 3)`` each.
        """
        self._check_open()
        if np.any(np.diff(traj.t_ns) <= 0):
            raise InputError("ground truth: times must strictly increase")
        folder = self._sensor_dir(GROUNDTRUTH_DIR)
        (folder / "data.csv").write_text(groundtruth_csv_text(traj, velocities_xyz, gyro_bias, accel_bias))
        (folder / "sensor.yaml").write_text(groundtruth_yaml(self.comment))

    def close(self) -> Path:
        """Write the cameras' data.csv and rename the staging folder to ``out_dir``; returns ``out_dir``."""
        self._check_open()
        try:
            for name, times in self._image_t_ns.items():
                rows = [f"{t},{t}.png" for t in times]
                (self.mav0 / name / "data.csv").write_text("\n".join([CAMERA_HEADER] + rows) + "\n")
            if self._staging is not None:
                self._staging.commit()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.out_dir

    def abort(self) -> None:
        """Remove the staging folder; ``out_dir`` is left as it was (unstaged: as far as it was written)."""
        if self._staging is not None:
            self._staging.discard()
        self._closed = True

    def __enter__(self) -> "EurocWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()
