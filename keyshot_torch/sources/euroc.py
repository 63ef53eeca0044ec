"""Reader of EuRoC ASL folders: ``mav0/{cam0,cam1,imu0,state_groundtruth_estimate0}``.

Small things (csv indexes, sensor.yaml files, IMU, ground truth) are parsed eagerly and strictly; images are
read lazily. Choices this reader makes:

* Only cam0 is required. cam1, imu0 and state_groundtruth_estimate0 are optional (``None`` / empty).
* A cam0 data.csv row whose image file is absent is a :class:`FormatError` naming the csv line, unless
  ``allow_missing_cam0=True``: then it is listed in :attr:`EurocSequence.missing_images` and skipped, and
  ``cam0_t_ns``, ``len()``, ``frames()`` and ``image("cam0", i)`` all index the cam0 frames that *have* an
  image. Missing cam1 images are always listed and skipped (the real EuRoC V1_01 ships such rows). A sequence
  with no cam0 image at all raises :class:`InputError`.
* IMU attached to a frame: the samples with ``t_prev < t <= t_frame``, where ``t_prev`` is the previous
  frame with an image (so no sample is lost around a skipped frame); the first frame gets every sample up to
  and including its own time. ``frames(start=k)`` attaches the same samples as a full pass would.
* Stereo: each cam0 frame is paired with the nearest cam1 frame (with an image) within a tolerance; when
  there is none, the pair is still yielded with ``right=None`` so that the left stream and its IMU stay
  complete.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Literal

import cv2
import numpy as np
from ..config import YamlError, parse_yaml
from ..errors import FormatError, InputError
from ..types import Camera, Frame, ImuSamples, StereoFrame, StereoRig, Trajectory
from . import csvio
from .images import check_every, read_image

IMU_NOISE_KEYS = ("gyroscope_noise_density", "gyroscope_random_walk",
                  "accelerometer_noise_density", "accelerometer_random_walk")
IMU_COLUMNS = ["w_RS_S_x", "w_RS_S_y", "w_RS_S_z", "a_RS_S_x", "a_RS_S_y", "a_RS_S_z"]
GROUNDTRUTH_COLUMNS = ["p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z",
                       "v_RS_R_x", "v_RS_R_y", "v_RS_R_z", "b_w_RS_S_x", "b_w_RS_S_y", "b_w_RS_S_z",
                       "b_a_RS_S_x", "b_a_RS_S_y", "b_a_RS_S_z"]
GROUNDTRUTH_DIR = "state_groundtruth_estimate0"
MAX_IMAGE_SIDE = 65535


# ----------------------------------------------------------------------------------------- sensor.yaml

def read_sensor_yaml(path: str | Path) -> dict:
    """A EuRoC sensor.yaml as a dict; the ``%YAML:1.0`` first line (which PyYAML rejects) is dropped, and numbers
    are read as by the configs (:func:`keyshot_torch.config.parse_yaml`: ``1e-3`` is a number)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file not found; every EuRoC sensor folder needs a sensor.yaml")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise FormatError(path, "not a UTF-8 text file") from None
    if lines and lines[0].startswith("%YAML"):
        lines[0] = ""  # keep the line numbers of the file in error messages
    try:
        data = parse_yaml("\n".join(lines))
    except YamlError as exc:
        raise FormatError(path, f"invalid YAML: {exc.problem}", exc.line) from None
    if not isinstance(data, dict):
        raise FormatError(path, f"expected a mapping of keys, got {type(data).__name__}")
    return data


def _value(data: dict, key: str, path: Path):
    if key not in data:
        raise FormatError(path, f"missing key '{key}'")
    return data[key]


def _as_number(value, key: str, path: Path) -> float:
    # A quoted number ("1.5") is accepted too.
    if isinstance(value, bool):
        raise FormatError(path, f"'{key}': expected a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise FormatError(path, f"'{key}': expected a number, got {value!r}") from None
    if not np.isfinite(number):
        raise FormatError(path, f"'{key}': expected a finite number, got {value!r}")
    return number


def _number(data: dict, key: str, path: Path) -> float:
    return _as_number(_value(data, key, path), key, path)


def _positive(data: dict, key: str, path: Path) -> float:
    value = _number(data, key, path)
    if value <= 0:
        raise FormatError(path, f"'{key}': expected a rate > 0, got {value}")
    return value


def _numbers(data: dict, key: str, count: int, path: Path) -> list[float]:
    values = _value(data, key, path)
    if not isinstance(values, list) or len(values) != count:
        raise FormatError(path, f"'{key}': expected a list of {count} numbers, got {values!r}")
    return [_as_number(v, key, path) for v in values]


def _matrix(data: dict, key: str, rows: int, cols: int, path: Path) -> np.ndarray:
    node = _value(data, key, path)
    if not isinstance(node, dict):
        raise FormatError(path, f"'{key}': expected a mapping with rows, cols and data")
    shape = (node.get("rows"), node.get("cols"))
    if shape != (rows, cols):
        raise FormatError(path, f"'{key}': expected rows: {rows}, cols: {cols}, got rows: {shape[0]}, "
                                f"cols: {shape[1]}")
    values = node.get("data")
    if not isinstance(values, list) or len(values) != rows * cols:
        raise FormatError(path, f"'{key}.data': expected a list of {rows * cols} numbers, got {values!r}")
    return np.array([_as_number(v, f"{key}.data", path) for v in values]).reshape(rows, cols)


def _rigid(data: dict, path: Path) -> np.ndarray:
    T = _matrix(data, "T_BS", 4, 4, path)
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5):
        raise FormatError(path, "'T_BS': expected a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T


def read_camera_yaml(path: str | Path) -> Camera:
    """A camera's sensor.yaml (pinhole, radial-tangential) as a :class:`Camera`; ``T_BS`` is ``T_body_cam``."""
    path = Path(path)
    data = read_sensor_yaml(path)
    for key, expected in (("camera_model", "pinhole"), ("distortion_model", "radial-tangential")):
        if data.get(key, expected) != expected:
            raise FormatError(path, f"'{key}': only '{expected}' is supported, got {data[key]!r}")
    resolution = _value(data, "resolution", path)
    if (not isinstance(resolution, list) or len(resolution) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_IMAGE_SIDE for v in resolution)):
        raise FormatError(path, f"'resolution': expected [width, height], integers in 1..{MAX_IMAGE_SIDE}, "
                                f"got {resolution!r}")
    fx, fy, cx, cy = _numbers(data, "intrinsics", 4, path)
    if fx <= 0 or fy <= 0:
        raise FormatError(path, f"'intrinsics': expected focal lengths fx, fy > 0, got {fx}, {fy}")
    distortion = tuple(_numbers(data, "distortion_coefficients", 4, path))
    return Camera(width=resolution[0], height=resolution[1], fx=fx, fy=fy, cx=cx, cy=cy,
                  distortion=distortion, T_body_cam=_rigid(data, path), rate_hz=_positive(data, "rate_hz", path))


def read_imu_yaml(path: str | Path) -> tuple[np.ndarray, dict]:
    """imu0/sensor.yaml as ``(T_body_imu (4, 4), noise)``; noise holds the four densities and ``rate_hz``."""
    path = Path(path)
    data = read_sensor_yaml(path)
    noise = {key: _number(data, key, path) for key in IMU_NOISE_KEYS}
    negative = [key for key, value in noise.items() if value < 0]
    if negative:
        raise FormatError(path, f"'{negative[0]}': expected a noise density >= 0, got {noise[negative[0]]}")
    noise["rate_hz"] = _positive(data, "rate_hz", path)
    return _rigid(data, path), noise


# ----------------------------------------------------------------------------------------- data.csv

def read_image_index(csv_path: str | Path) -> tuple[np.ndarray, list[Path], list[int]]:
    """A camera's data.csv as ``(t_ns (N,) int64, image paths, line numbers)``, times strictly increasing."""
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise FormatError(csv_path, "file not found; a EuRoC camera folder needs data.csv "
                                    "(#timestamp [ns],filename)")
    rows = csvio.read_rows(csv_path, widths=2)
    t_ns = csvio.int_column(csv_path, rows)
    lines = [line for line, _ in rows]
    csvio.check_increasing(csv_path, t_ns, lines)
    paths = []
    for line, (_, name) in rows:
        if not name or Path(name).is_absolute() or ".." in Path(name).parts:
            raise FormatError(csv_path, f"filename: expected a file name inside data/, got {name!r}", line)
        paths.append(csv_path.parent / "data" / name)
    return t_ns, paths, lines


def read_imu_csv(path: str | Path) -> ImuSamples:
    """imu0/data.csv (``t_ns``, gyro ``w_RS_S`` xyz, accel ``a_RS_S`` xyz) as :class:`ImuSamples`."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file not found; a EuRoC imu0 folder needs data.csv")
    rows = csvio.read_rows(path, widths=7)
    t_ns = csvio.int_column(path, rows)
    csvio.check_increasing(path, t_ns, [line for line, _ in rows])
    values = csvio.float_columns(path, rows, 1, 6, IMU_COLUMNS)
    return ImuSamples(t_ns, values[:, :3].copy(), values[:, 3:].copy())


@dataclass(frozen=True)
class EurocGroundtruth:
    """A state_groundtruth_estimate0/data.csv: body poses and, with 17 columns, velocities and biases.

    Shape:
        velocities_xyz, gyro_bias, accel_bias: ``(N, 3)`` each, or None for an 8-column file.
    """

    trajectory: Trajectory
    velocities_xyz: np.ndarray | None
    gyro_bias: np.ndarray | None
    accel_bias: np.ndarray | None


def read_groundtruth_csv(path: str | Path,
                         duplicates: Literal["error", "keep_first", "keep_all"] = "error") -> EurocGroundtruth:
    """A EuRoC ground-truth csv: ``t_ns, p xyz, q wxyz`` and optionally ``v xyz, b_w xyz, b_a xyz``.

    Every row has the same number of columns: 8 or more; with 17 or more, velocities and biases are
    read too. Quaternions are normalised. ``duplicates="keep_first"`` keeps the first of rows with equal
    times instead of raising FormatError, and times that go back raise; ``"keep_all"`` keeps every row in
    file order, repeated and decreasing times included (evo's reading, for evaluation). The trajectory's
    ``t_s`` are evo's seconds of the rows, ``float(t_ns) / 1e9``.
    """
    path = Path(path)
    rows = csvio.read_rows(path, widths=(8, None))
    if rows and any(len(fields) != len(rows[0][1]) for _, fields in rows):
        line = next(line for line, fields in rows if len(fields) != len(rows[0][1]))
        raise FormatError(path, f"expected {len(rows[0][1])} fields as on line {rows[0][0]}", line)
    t_ns = csvio.int_column(path, rows)
    lines = np.array([line for line, _ in rows], dtype=int)
    if duplicates == "keep_first":
        keep = csvio.first_of_duplicates(path, t_ns, lines)
        rows, t_ns, lines = [rows[i] for i in keep], t_ns[keep], lines[keep]
    elif duplicates == "error":
        csvio.check_increasing(path, t_ns, lines)
    elif duplicates != "keep_all":
        raise InputError(f"duplicates={duplicates!r}: expected 'error', 'keep_first' or 'keep_all'")
    full = bool(rows) and len(rows[0][1]) >= 17
    values = csvio.float_columns(path, rows, 1, 16 if full else 7, GROUNDTRUTH_COLUMNS)
    quats = csvio.unit_quaternions(path, values[:, 3:7], lines)
    trajectory = Trajectory(t_ns, values[:, :3].copy(), quats, t_s=t_ns.astype(np.float64) / 1e9)
    if not full:
        return EurocGroundtruth(trajectory, None, None, None)
    return EurocGroundtruth(trajectory, values[:, 7:10].copy(), values[:, 10:13].copy(), values[:, 13:16].copy())


def find_mav0(path: str | Path) -> Path:
    """The ``mav0`` folder of ``path`` (``path`` itself or its ``mav0`` child); InputError otherwise."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir() and path.name == "mav0":
        return path
    if (path / "mav0").is_dir():
        return path / "mav0"
    raise InputError(f"{path}: not a EuRoC ASL folder (expected a mav0/ folder in it, or mav0 itself)")


def _median_rate_hz(t_ns: np.ndarray) -> float:
    return 1e9 / float(np.median(np.diff(t_ns))) if len(t_ns) > 1 else 0.0


def _read_image(path: Path, gray: bool, camera: Camera) -> np.ndarray:
    image = read_image(path, cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if image.shape[:2] != (camera.height, camera.width):
        raise FormatError(path, f"image is {image.shape[1]}x{image.shape[0]}, sensor.yaml says "
                                f"{camera.width}x{camera.height}")
    return image if gray else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


# ----------------------------------------------------------------------------------------- the sequence

class EurocSequence:
    """A EuRoC ASL sequence. See the module docstring for how missing images and IMU blocks are handled.

    Args:
        path: the folder containing ``mav0`` or ``mav0`` itself.
        gray: image mode used by plain iteration (``for frame in seq``).
        stereo_tolerance_ns: largest cam0/cam1 time difference paired by :meth:`stereo_frames`.

    Attributes:
        root: the folder holding ``mav0``; ``mav0``: the mav0 folder.
        cam0, cam1: cameras from sensor.yaml (cam1 None when absent); rig: StereoRig or None.
        cam0_t_ns, cam1_t_ns: ``(N,)`` int64 times of the frames that have an image.
        imu: every IMU sample (empty when there is no imu0); imu_noise: the four noise densities and
            ``rate_hz`` from imu0/sensor.yaml (empty dict without imu0); T_body_imu: ``(4, 4)`` or None.
        groundtruth: ``T_world_body`` poses or None; groundtruth_velocities, groundtruth_gyro_bias,
            groundtruth_accel_bias: ``(M, 3)`` arrays (None without ground truth or for 8 columns).
        missing_images: ``(camera, t_ns, path)`` of every data.csv row whose image file is absent.
        resize: always None; EuRoC frames keep their native size so the calibration stays valid.
    """

    resize = None

    def __init__(self, path: str | Path, *, gray: bool = True, stereo_tolerance_ns: int = 1_000_000,
                 allow_missing_cam0: bool = False):
        self.mav0 = find_mav0(path)
        self.root = self.mav0.parent
        self.gray = gray
        self.stereo_tolerance_ns = int(stereo_tolerance_ns)
        self.missing_images: list[tuple[str, int, Path]] = []
        if not (self.mav0 / "cam0").is_dir():
            raise InputError(f"{self.mav0}: no cam0 folder; a EuRoC sequence needs at least cam0")
        self.cam0 = read_camera_yaml(self.mav0 / "cam0" / "sensor.yaml")
        self.cam0_t_ns, self._cam0_paths = self._read_camera_index("cam0", allow_missing_cam0)
        if len(self.cam0_t_ns) == 0:
            raise InputError(f"{self.mav0 / 'cam0'}: no cam0 image exists (data.csv lists "
                             f"{len(self.missing_images)} missing files)")
        self.cam1, self.rig = None, None
        self.cam1_t_ns, self._cam1_paths = np.zeros(0, np.int64), []
        if (self.mav0 / "cam1").is_dir():
            self.cam1 = read_camera_yaml(self.mav0 / "cam1" / "sensor.yaml")
            self.cam1_t_ns, self._cam1_paths = self._read_camera_index("cam1")
            self.rig = StereoRig(self.cam0, self.cam1)
        self.imu, self.imu_noise, self.T_body_imu = ImuSamples.empty(), {}, None
        if (self.mav0 / "imu0").is_dir():
            self.T_body_imu, self.imu_noise = read_imu_yaml(self.mav0 / "imu0" / "sensor.yaml")
            self.imu = read_imu_csv(self.mav0 / "imu0" / "data.csv")
        self.groundtruth = None
        self.groundtruth_velocities = self.groundtruth_gyro_bias = self.groundtruth_accel_bias = None
        if (self.mav0 / GROUNDTRUTH_DIR / "data.csv").is_file():
            gt = read_groundtruth_csv(self.mav0 / GROUNDTRUTH_DIR / "data.csv")
            self.groundtruth = gt.trajectory
            self.groundtruth_velocities = gt.velocities_xyz
            self.groundtruth_gyro_bias, self.groundtruth_accel_bias = gt.gyro_bias, gt.accel_bias

    def _read_camera_index(self, name: str, allow_missing: bool = True) -> tuple[np.ndarray, list[Path]]:
        csv_path = self.mav0 / name / "data.csv"
        t_ns, paths, lines = read_image_index(csv_path)
        present = np.array([p.is_file() for p in paths], dtype=bool)
        if not allow_missing and not present.all() and present.any():
            k = int(np.argmin(present))
            raise FormatError(csv_path, f"image {paths[k]} listed here does not exist "
                                        f"({int((~present).sum())} missing; allow missing images to skip them)",
                              lines[k])
        self.missing_images += [(name, int(t), p) for t, p, ok in zip(t_ns, paths, present) if not ok]
        return t_ns[present], [p for p, ok in zip(paths, present) if ok]

    def __len__(self) -> int:
        return len(self.cam0_t_ns)

    def __iter__(self) -> Iterator[Frame]:
        return self.cam0_frames(gray=self.gray)

    @property
    def fps(self) -> float:
        """Frame rate measured from the cam0 timestamps (median interval)."""
        return _median_rate_hz(self.cam0_t_ns)

    def image(self, camera: str | int, index: int, gray: bool | None = None) -> np.ndarray:
        """Image ``index`` (among the frames that have one) of ``camera`` (``"cam0"``/``0`` or ``"cam1"``/``1``).

        Shape: ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8.
        """
        name = f"cam{camera}" if isinstance(camera, int) else camera
        if name not in ("cam0", "cam1") or (name == "cam1" and self.cam1 is None):
            raise InputError(f"{self.mav0}: no camera {camera!r} (have cam0{', cam1' if self.cam1 else ''})")
        paths, cam = (self._cam0_paths, self.cam0) if name == "cam0" else (self._cam1_paths, self.cam1)
        if not 0 <= index < len(paths):
            raise InputError(f"{self.mav0 / name}: image index {index} out of range 0..{len(paths) - 1}")
        return _read_image(paths[index], self.gray if gray is None else gray, cam)

    def _frame_range(self, start: int, stop: int | None) -> range:
        n = len(self)
        stop = n if stop is None else stop
        if not (0 <= start <= n and 0 <= stop):
            raise InputError(f"{self.mav0}: frame range {start}:{stop} outside 0..{n}")
        return range(start, min(stop, n))

    def imu_before(self, index: int) -> ImuSamples:
        """IMU samples since the previous cam0 frame (all samples up to the first frame for index 0)."""
        if len(self.imu) == 0:
            return self.imu
        t = int(self.cam0_t_ns[index])
        t_prev = int(self.cam0_t_ns[index - 1]) if index > 0 else int(self.imu.t_ns[0]) - 1
        return self.imu.between(t_prev, t)

    def frames(self, every: int = 1, gray_size: tuple[int, int] | None = None) -> Iterator[Frame]:
        """Every cam0 frame with its IMU samples (the :class:`~keyshot_torch.sources.open.FrameSource` read); only
        frames ``0, every, 2 * every, ...`` have their image read, the others come with ``image`` None.
        ``gray_size`` is accepted for the protocol and ignored: the calibration belongs to the native size."""
        every = check_every(every)
        for i, t in enumerate(self.cam0_t_ns):
            yield Frame(i, int(t), self.image("cam0", i) if i % every == 0 else None, self.imu_before(i))

    def cam0_frames(self, start: int = 0, stop: int | None = None, gray: bool | None = None) -> Iterator[Frame]:
        """cam0 frames ``start <= index < stop`` with the IMU samples since the previous frame attached."""
        gray = self.gray if gray is None else gray
        for i in self._frame_range(start, stop):
            yield Frame(i, int(self.cam0_t_ns[i]), self.image("cam0", i, gray), self.imu_before(i))

    def stereo_partner(self, index: int) -> int | None:
        """Index of the cam1 frame paired with cam0 frame ``index``, or None (no cam1 image within tolerance)."""
        if len(self.cam1_t_ns) == 0:
            return None
        t = self.cam0_t_ns[index]
        j = int(np.searchsorted(self.cam1_t_ns, t))
        near = [k for k in (j - 1, j) if 0 <= k < len(self.cam1_t_ns)]
        best = min(near, key=lambda k: abs(int(self.cam1_t_ns[k]) - int(t)))
        return best if abs(int(self.cam1_t_ns[best]) - int(t)) <= self.stereo_tolerance_ns else None

    def stereo_frames(self, start: int = 0, stop: int | None = None,
                      gray: bool | None = None) -> Iterator[StereoFrame]:
        """Time-matched stereo pairs; ``right`` is None where cam1 has no image within the tolerance."""
        if self.cam1 is None:
            raise InputError(f"{self.mav0}: no cam1 folder; stereo frames need cam0 and cam1")
        gray = self.gray if gray is None else gray
        for i in self._frame_range(start, stop):
            j = self.stereo_partner(i)
            right = None if j is None else self.image("cam1", j, gray)
            yield StereoFrame(i, int(self.cam0_t_ns[i]), self.image("cam0", i, gray), right, self.imu_before(i))

    def summary(self) -> dict:
        """Plain-type facts for ``keyshot info``."""
        t = self.cam0_t_ns
        out = {
            "format": "euroc",
            "path": str(self.root),
            "frames": len(self),
            "rate_hz": self.fps,
            "duration_s": (int(t[-1]) - int(t[0])) / 1e9,
            "resolution": [self.cam0.width, self.cam0.height],
            "stereo": self.rig is not None,
            "stereo_pairs": sum(self.stereo_partner(i) is not None for i in range(len(self))) if self.rig else 0,
            "baseline_m": self.rig.baseline_m if self.rig else None,
            "imu_samples": len(self.imu),
            "imu_rate_hz": _median_rate_hz(self.imu.t_ns),
            "groundtruth_poses": len(self.groundtruth) if self.groundtruth is not None else 0,
            "groundtruth_span_s": ((int(self.groundtruth.t_ns[-1]) - int(self.groundtruth.t_ns[0])) / 1e9
                                   if self.groundtruth is not None and len(self.groundtruth) else 0.0),
            "missing_images": len(self.missing_images),
        }
        return out
