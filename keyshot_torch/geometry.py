"""Small rigid-body helpers in numpy (quaternions are Hamilton, ``w`` first unless named otherwise) and the
3 x 3 image balance grid shared by the geometric selector and the learned policy's features."""
from __future__ import annotations

import numpy as np

from .errors import ShapeError


def quat_wxyz_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions to rotation matrices.

    Shape: ``(..., 4)`` -> ``(..., 3, 3)``. Inputs are normalised first.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions with ``w >= 0``.

    Shape: ``(..., 3, 3)`` -> ``(..., 4)``.
    """
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    for i, m in enumerate(flat):
        tr = np.trace(m)
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        else:
            k = int(np.argmax(np.diag(m)))
            j, l = (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[k, k] - m[j, j] - m[l, l])
            q = np.empty(4)
            q[0] = (m[l, j] - m[j, l]) / s
            q[1 + k] = 0.25 * s
            q[1 + j] = (m[j, k] + m[k, j]) / s
            q[1 + l] = (m[l, k] + m[k, l]) / s
            out[i] = q
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 0] < 0] *= -1
    return out.reshape(R.shape[:-2] + (4,))


def poses_from_xyz_quat(positions_xyz: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Shape: ``(N, 3)``, ``(N, 4)`` -> ``(N, 4, 4)``."""
    n = len(positions_xyz)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = quat_wxyz_to_matrix(quat_wxyz)
    T[:, :3, 3] = positions_xyz
    return T


def skew(v: np.ndarray) -> np.ndarray:
    """Shape: ``(3,)`` -> ``(3, 3)`` cross-product matrix (:func:`hat` of one vector)."""
    return hat(v)


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' formula. Shape: ``(3,)`` rotation vector -> ``(3, 3)``."""
    theta = float(np.linalg.norm(omega))
    K = skew(omega)
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K


def hat(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices. Shape: ``(..., 3)`` -> ``(..., 3, 3)``."""
    v = np.asarray(v, float)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return K


def so3_exp_batch(rotvecs: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, vectorised. Shape: ``(..., 3)`` -> ``(..., 3, 3)``."""
    v = np.asarray(rotvecs, float)
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    K = hat(v)
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_exp` (angles in [0, pi]). Shape: ``(..., 3, 3)`` -> ``(..., 3)``.

    The angle is ``atan2(sin, cos)`` (``arccos`` loses half the digits near 0 and near pi); beyond 120 degrees the
    antisymmetric part loses the axis, so there it comes from the quaternion, whose vector part keeps the axis
    and its sign up to pi itself.
    """
    R = np.asarray(R, float)
    flat = R.reshape(-1, 3, 3)
    w = np.stack([flat[:, 2, 1] - flat[:, 1, 2], flat[:, 0, 2] - flat[:, 2, 0], flat[:, 1, 0] - flat[:, 0, 1]], -1)
    sin = 0.5 * np.linalg.norm(w, axis=-1)
    cos = 0.5 * (np.trace(flat, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(sin, cos)
    small = sin < 1e-8
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    out = scale[:, None] * w
    wide = cos < -0.5
    if np.any(wide):
        q = quat_wxyz_from_matrix(flat[wide])
        vec_norm = np.linalg.norm(q[:, 1:], axis=1, keepdims=True)
        out[wide] = 2.0 * np.arctan2(vec_norm, q[:, :1]) * q[:, 1:] / np.maximum(vec_norm, 1e-300)
    return out.reshape(R.shape[:-2] + (3,))


def slerp(R0: np.ndarray, R1: np.ndarray, f) -> np.ndarray:
    """Geodesic interpolation ``R0 exp(f log(R0^T R1))`` of rotations: ``R0`` at ``f = 0``, ``R1`` at ``f = 1``.

    Shape: R0, R1 ``(..., 3, 3)``, f ``(...)``, broadcast together -> ``(..., 3, 3)``.
    """
    R0 = np.asarray(R0, float)
    delta = so3_log(np.swapaxes(R0, -1, -2) @ np.asarray(R1, float))
    return R0 @ so3_exp_batch(np.asarray(f, float)[..., None] * delta)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, f) -> np.ndarray:
    """Poses between ``T0`` (``f = 0``) and ``T1`` (``f = 1``): rotation by :func:`slerp`, translation linear.

    Shape: T0, T1 ``(..., 4, 4)``, f ``(...)``, broadcast together -> ``(..., 4, 4)``.
    """
    T0, T1 = np.asarray(T0, float), np.asarray(T1, float)
    f = np.asarray(f, float)
    R = slerp(T0[..., :3, :3], T1[..., :3, :3], f)
    out = np.zeros(R.shape[:-2] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = (1 - f[..., None]) * T0[..., :3, 3] + f[..., None] * T1[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out


def umeyama(source_xyz: np.ndarray, target_xyz: np.ndarray, weights: np.ndarray | None = None,
            with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The similarity (``with_scale``) or rigid transform minimising ``sum_i w_i |target_i - (s R source_i + t)|^2``
    (Umeyama 1991; Kabsch without scale).

    Closed form: centre both sets on their weighted means (weights normalised to sum 1, uniform by default), take
    the SVD of the weighted cross-covariance ``H = sum w_i a_i b_i^T = U diag(d) V^T`` (``a``, ``b`` the centred
    source and target); ``R = V D U^T`` with ``D = diag(1, 1, det(V U^T))`` (a proper rotation where a reflection
    would fit better), ``s = tr(diag(d) D) / sum w_i |a_i|^2`` (else 1), ``t = mean_target - s R mean_source``.

    Shape: source_xyz, target_xyz ``(N, 3)`` with N >= 3, weights ``(N,)`` >= 0 -> R ``(3, 3)``, t ``(3,)``,
    s float (NaN with scale when the source points coincide) and the singular values ``d`` ``(3,)`` (descending;
    ``d[1]`` near 0 when the points are collinear or coincident, the rotation about their line then being
    undetermined: the callers' degeneracy test).

    Raises:
        ShapeError: not two ``(N, 3)`` arrays of one shape, N < 3, or weights not ``(N,)``, non-negative and not
            all zero.
    """
    source, target = np.asarray(source_xyz, float), np.asarray(target_xyz, float)
    if source.ndim != 2 or source.shape[1] != 3 or target.shape != source.shape:
        raise ShapeError(f"umeyama: expected two (N, 3) arrays of the same shape, got {source.shape} and "
                         f"{target.shape}")
    n = len(source)
    if n < 3:
        raise ShapeError(f"umeyama: expected at least 3 point pairs, got {n}")
    w = np.ones(n) if weights is None else np.asarray(weights, float)
    if w.shape != (n,) or np.any(w < 0) or not w.sum() > 0:
        raise ShapeError(f"umeyama weights: expected ({n},) non-negative, not all zero")
    w = w / w.sum()
    mean_source, mean_target = w @ source, w @ target
    centred_source = source - mean_source
    H = centred_source.T @ ((target - mean_target) * w[:, None])
    U, d, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    s = 1.0
    if with_scale:
        variance = float(w @ np.sum(centred_source**2, axis=1))
        s = float(np.trace(np.diag(d) @ D) / variance) if variance > 0 else float("nan")
    return R, mean_target - s * R @ mean_source, s, d


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``(4, 4)`` ``T_world_cam`` of a camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


GRID = 3
"""The balance grid is GRID x GRID cells over the image."""

INVALID = -1
"""The cell of a point whose pixel is not finite."""


def grid_cells(uv: np.ndarray, image_size: tuple[int, int], grid: int = GRID) -> np.ndarray:
    """Row-major cell index ``row * grid + col`` of each pixel position; points outside go to the border cell.

    Shape: uv ``(K, 2)`` -> ``(K,)`` int64 (:data:`INVALID` where uv is not finite).
    """
    width, height = image_size
    uv = np.asarray(uv, dtype=float)
    col, row = uv[:, 0] * (grid / width), uv[:, 1] * (grid / height)
    finite = np.isfinite(col) & np.isfinite(row)
    all_finite = bool(finite.all())
    if not all_finite:
        col, row = np.where(finite, col, 0.0), np.where(finite, row, 0.0)
    col = np.minimum(np.maximum(col.astype(np.int64), 0), grid - 1)  # truncation == floor for col >= 0
    row = np.minimum(np.maximum(row.astype(np.int64), 0), grid - 1)
    cells = row * grid + col
    if not all_finite:
        cells[~finite] = INVALID
    return cells


def cell_counts(cells: np.ndarray, weights: np.ndarray | None = None, grid: int = GRID) -> np.ndarray:
    """Per-cell sums of ``weights`` (default: counts) of :func:`grid_cells` indices; invalid cells are left out.

    Shape: cells ``(K,)``, weights ``(K,)`` -> ``(grid, grid)`` (row, column), int64 counts or float sums.
    """
    cells = np.asarray(cells, dtype=np.int64)
    valid = cells != INVALID
    if not valid.all():
        cells, weights = cells[valid], None if weights is None else np.asarray(weights)[valid]
    return np.bincount(cells, weights=weights, minlength=grid * grid).reshape(grid, grid)


def balance_distance(counts: np.ndarray) -> float:
    """Distance (in cells) from the centre cell of the count-weighted centre of gravity of a square count grid.

    Cell centres sit at coordinates ``0 .. grid - 1`` along rows and columns, so on the 3 x 3 grid the distance
    runs from 0 to ``sqrt(2)``. NaN when all counts are zero: nothing has no centre of gravity, and the geometric
    selector ranks such a frame last among its balance candidates (the learned policy's feature maps it to 0, a
    finite input, like its other degenerate cases).

    Shape: ``(grid, grid)`` (row, column) -> scalar.
    """
    counts = np.asarray(counts, dtype=float)
    total = counts.sum()
    if total <= 0:
        return float("nan")
    coords = np.arange(counts.shape[0], dtype=float)
    row = (counts.sum(axis=1) @ coords) / total
    col = (counts.sum(axis=0) @ coords) / total
    centre = (counts.shape[0] - 1) / 2
    return float(np.hypot(row - centre, col - centre))
