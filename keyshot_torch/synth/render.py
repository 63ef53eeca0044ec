"""A batched torch ray-caster for a :class:`~keyshot_torch.synth.scene.Scene` (ideal pinhole, no distortion).

Pixel convention: the centre of pixel column ``u`` lies at the integer coordinate ``u``, so the ray through
pixel ``(u, v)`` is ``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera frame (x right, y down, z forward);
:func:`visible_landmarks` projects with the same convention.

How a frame is cast: for every quad the camera sees from its front side, three functions of the pixel
coordinates are affine (a homography of the quad's plane): the inverse z-depth ``w = 1 / z`` and the
quad coordinates scaled by it, ``s * w`` and ``t * w``. Each quad is evaluated only inside the bounding box
of its projection (clipped at a near plane); a pixel belongs to the quad when ``0 <= s, t <= 1`` and keeps
the nearest one (largest ``w``). A second pass gathers, per pixel, the winning quad's texture-coordinate
rows and samples a texture atlas with one bilinear ``grid_sample``.

Image formation after the cast: optional per-quad Lambertian shading from a fixed directional light, the
falloff of the light of lamps under the ceiling (``lamp_spacing_m`` > 0: dark regions between them), the
mean over motion-blur sub-poses, an exposure gain per frame, read and shot noise (only when a Generator is
given), clipping to [0, 1].

Torch threads are left as the caller set them (``torch.set_num_threads``); nothing global changes here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import InputError, ShapeError
from ..geometry import interpolate_pose
from ..types import Camera
from .config import RenderConfig
from .scene import Landmarks, Scene

LIGHT_DIR_WORLD = np.array([0.35, 0.55, 0.75]) / np.linalg.norm([0.35, 0.55, 0.75])  # towards the light
AMBIENT = 0.6  # shade = AMBIENT + (1 - AMBIENT) * dot(normal, light), in [0.2, 1]
NEAR_M = 1e-3
INSIDE_SLACK = 1e-4  # quads are grown by this fraction of their size, so shared edges leave no pinholes
LUMA_RGB = (0.299, 0.587, 0.114)


@dataclass
class RenderOutput:
    """What :meth:`Renderer.render` returns.

    Shape:
        image: ``(B, C, H, W)`` float32 in [0, 1], C = 3 (RGB) or 1 (gray).
        depth: ``(B, H, W)`` float32 z-depth in the camera frame, ``inf`` where nothing was hit.
        normals: ``(B, H, W, 3)`` float32 world-frame unit normals, zero where nothing was hit.
        quad_index: ``(B, H, W)`` int64 index into ``scene.quads``, -1 where nothing was hit.
    """

    image: torch.Tensor
    depth: torch.Tensor
    normals: torch.Tensor
    quad_index: torch.Tensor


def _numpy(value) -> np.ndarray:
    return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)


def _as_poses(T_world_cam, sub_poses: bool = True) -> np.ndarray:
    """Check and convert poses to float64 numpy ``(B, S, 4, 4)`` (S = 1 for a ``(B, 4, 4)`` input)."""
    poses = np.asarray(_numpy(T_world_cam), dtype=float)
    shapes = (3, 4) if sub_poses else (3,)
    if poses.ndim not in shapes or poses.shape[-2:] != (4, 4) or 0 in poses.shape:
        expected = "(B, 4, 4) or (B, S, 4, 4)" if sub_poses else "(B, 4, 4)"
        raise ShapeError(f"T_world_cam: expected shape {expected}, got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ShapeError("T_world_cam: expected finite values, got NaN or inf")
    if not np.allclose(poses[..., 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ShapeError("T_world_cam: expected homogeneous poses with last row [0, 0, 0, 1]")
    return poses if poses.ndim == 4 else poses[:, None]


def _dual_basis(edge_u: np.ndarray, edge_v: np.ndarray) -> np.ndarray:
    """Vectors ``a_u, a_v`` in the quad's plane with ``(p - origin) . a_u = s`` (and ``t``).

    Shape: ``(Q, 3)``, ``(Q, 3)`` -> ``(Q, 2, 3)``.
    """
    edges = np.stack([edge_u, edge_v], axis=1)
    gram = edges @ edges.transpose(0, 2, 1)
    return np.linalg.solve(gram, edges)


class Renderer:
    """Ray-cast a scene for one pinhole camera.

    Args:
        scene: the textured quads.
        camera: an undistorted pinhole (``camera.distortion`` must be zeros).
        config: shading, noise, motion blur and exposure settings.
        color: RGB output (C = 3) if True, else luminance (C = 1).
    """

    def __init__(self, scene: Scene, camera: Camera, config: RenderConfig = RenderConfig(), color: bool = True):
        if camera.is_distorted:
            raise InputError(f"Renderer: camera.distortion must be zeros (ideal pinhole), got {camera.distortion}")
        if camera.width <= 0 or camera.height <= 0 or camera.fx <= 0 or camera.fy <= 0:
            raise InputError(f"Renderer: expected positive image size and focal lengths, got {camera.width}x"
                             f"{camera.height} pixels, fx {camera.fx}, fy {camera.fy}")
        if not isinstance(config, RenderConfig):
            raise InputError(f"Renderer: config must be a RenderConfig, got {type(config).__name__}")
        self.scene, self.camera, self.config, self.color = scene, camera, config, color
        quads = scene.quads
        self._origin = np.array([q.origin for q in quads])
        self._edge_u = np.array([q.edge_u for q in quads])
        self._edge_v = np.array([q.edge_v for q in quads])
        self._dual = _dual_basis(self._edge_u, self._edge_v)
        self._tiles = np.array([q.tiles_uv for q in quads])
        self._normal = np.array([q.normal for q in quads])
        self._k_inv = np.linalg.inv(camera.K)
        self._u = torch.arange(camera.width, dtype=torch.float32)
        self._v = torch.arange(camera.height, dtype=torch.float32)[:, None]

        self._atlas, corners_xy, self._texel_scale = self._build_atlas(scene.textures, color)
        self._offsets = np.array([corners_xy[q.texture_id] for q in quads])
        # Per-quad tables; row 0 stands for "no hit" so a gather can index with quad_index + 1.
        shade = AMBIENT + (1.0 - AMBIENT) * self._normal @ LIGHT_DIR_WORLD if config.shading else np.ones(len(quads))
        self._shade_table = torch.tensor(np.concatenate([[0.0], shade]), dtype=torch.float32)
        self._normal_table = torch.tensor(np.concatenate([np.zeros((1, 3)), self._normal]), dtype=torch.float32)
        self.lamps_xyz = lamp_positions(scene.room_min_xyz, scene.room_max_xyz, config.lamp_spacing_m)

    @staticmethod
    def _build_atlas(textures: np.ndarray, color: bool) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
        """Pack textures, each padded by one wrapped row and column, into one ``(1, C, Ha, Wa)`` image.

        Returns the atlas, per texture the normalised ``grid_sample`` coordinate of its texel (0, 0), and
        the normalised length of one texture side (x, y).
        """
        count, size = textures.shape[:2]
        cell = size + 1
        cols = int(np.ceil(np.sqrt(count)))
        rows = int(np.ceil(count / cols))
        atlas = np.zeros((rows * cell, cols * cell, 3), np.float32)
        corners = np.zeros((count, 2))
        for k, texture in enumerate(textures):
            r, c = divmod(k, cols)
            atlas[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = np.pad(texture, ((0, 1), (0, 1), (0, 0)),
                                                                              mode="wrap") / 255.0
            corners[k] = c * cell, r * cell
        if not color:
            atlas = atlas @ np.array(LUMA_RGB, np.float32)[:, None]
        extent = np.array([atlas.shape[1] - 1, atlas.shape[0] - 1], float)  # align_corners=True
        tensor = torch.from_numpy(np.ascontiguousarray(atlas.transpose(2, 0, 1)))[None]
        return tensor, 2.0 * corners / extent - 1.0, 2.0 * size / extent

    # -----------------------------------------------------------------------------------------------------
    def render(self, T_world_cam, rng: np.random.Generator | None = None, exposure=None) -> RenderOutput:
        """Render a batch of frames.

        Args:
            T_world_cam: ``(B, 4, 4)`` camera -> world, numpy or torch; or ``(B, S, 4, 4)``: S motion-blur
                sub-poses per frame whose images are averaged. Depth, normals and quad_index then belong
                to sub-pose ``S // 2`` (the middle one for odd S).
            rng: draws, in this order, the exposure gains (if ``config.exposure_jitter > 0`` and
                ``exposure`` is None: gain = exp(jitter * N(0, 1)) per frame) and the seed of the pixel noise
                (``config.noise_std``). Without rng the image is noise-free and the gain 1.
            exposure: a gain, or ``(B,)`` gains, multiplying each frame (overrides the jitter).
        """
        poses = _as_poses(T_world_cam)
        batch, samples = poses.shape[:2]
        gains = self._gains(batch, rng, exposure)
        images, inverse_depths, indices = [], [], []
        with torch.no_grad():
            for frame in poses:
                total = None
                for k, pose in enumerate(frame):
                    inverse_depth, index, rows = self._rasterize(pose)
                    image = self._texture(inverse_depth, index, rows)
                    if len(self.lamps_xyz):
                        image.mul_(self._light(inverse_depth, pose))
                    total = image if total is None else total.add_(image)
                    if k == samples // 2:
                        inverse_depths.append(inverse_depth)
                        indices.append(index)
                images.append(total / samples if samples > 1 else total)
            image = torch.stack(images)
            image.mul_(torch.as_tensor(gains, dtype=torch.float32).view(-1, 1, 1, 1))
            if rng is not None and (self.config.noise_std > 0 or self.config.shot_noise > 0):
                generator = torch.Generator().manual_seed(int(rng.integers(2**63 - 1)))
                noise = torch.randn(image.shape, generator=generator)
                if self.config.shot_noise > 0:
                    std = image.clamp(min=0.0).mul_(self.config.shot_noise).add_(self.config.noise_std ** 2).sqrt_()
                    image.add_(noise.mul_(std))
                else:
                    image.add_(noise.mul_(self.config.noise_std))
            image.clamp_(0.0, 1.0)
            quad_index = torch.stack(indices)
            return RenderOutput(image=image, depth=torch.stack(inverse_depths).reciprocal_(),
                                normals=F.embedding(quad_index + 1, self._normal_table), quad_index=quad_index)

    def render_blurred(self, T_world_cam_start, T_world_cam_end, rng: np.random.Generator | None = None,
                       exposure=None) -> RenderOutput:
        """Motion blur between two ``(B, 4, 4)`` poses with ``config.motion_blur_samples`` sub-poses.

        Sub-poses are evenly spaced from start to end inclusive (one sample: the midpoint), rotation
        interpolated on SO(3), translation linearly; see :meth:`render` for the outputs.
        """
        start = _as_poses(T_world_cam_start, sub_poses=False)[:, 0]
        end = _as_poses(T_world_cam_end, sub_poses=False)[:, 0]
        if start.shape != end.shape:
            raise ShapeError(f"render_blurred: start {start.shape} and end {end.shape} poses differ in shape")
        count = self.config.motion_blur_samples
        fractions = np.linspace(0.0, 1.0, count) if count > 1 else np.array([0.5])
        poses = interpolate_pose(start[:, None], end[:, None], fractions[None, :])
        return self.render(poses, rng=rng, exposure=exposure)

    def _gains(self, batch: int, rng, exposure) -> np.ndarray:
        if exposure is not None:
            gains = np.array(exposure, dtype=float).reshape(-1)
            if gains.size == 1:
                gains = np.full(batch, gains[0])
            if gains.shape != (batch,) or not np.all(np.isfinite(gains)) or np.any(gains < 0):
                raise ShapeError(f"exposure: expected a non-negative gain or ({batch},) gains, got {exposure!r}")
            return gains
        if rng is not None and self.config.exposure_jitter > 0:
            return np.exp(self.config.exposure_jitter * rng.standard_normal(batch))
        return np.ones(batch)

    def _light(self, inverse_depth: torch.Tensor, T_world_cam: np.ndarray) -> torch.Tensor:
        """The lamps' light at every pixel's surface point of one frame, in ``[ambient_light, 1]``.

        Shape: inverse_depth ``(H, W)`` -> ``(H, W)`` (misses get the ambient level).
        """
        cfg = self.config
        cam = self.camera
        depth = inverse_depth.clamp_min(1e-6).reciprocal()
        R = torch.tensor(T_world_cam[:3, :3], dtype=torch.float32)
        centre = torch.tensor(T_world_cam[:3, 3], dtype=torch.float32)
        x = (self._u - cam.cx) / cam.fx * depth
        y = (self._v - cam.cy) / cam.fy * depth
        points_world = torch.stack([x, y, depth], dim=-1) @ R.T + centre
        lamps = torch.tensor(self.lamps_xyz, dtype=torch.float32)
        nearest_sq = torch.cdist(points_world.view(-1, 3), lamps).min(dim=1).values.square_().view(depth.shape)
        falloff = nearest_sq.div_(cfg.lamp_radius_m ** 2).add_(1.0).reciprocal_()
        light = falloff.mul_(1.0 - cfg.ambient_light).add_(cfg.ambient_light)
        return light.masked_fill_(inverse_depth <= 0, cfg.ambient_light)

    # -----------------------------------------------------------------------------------------------------
    def _rasterize(self, T_world_cam: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
        """Nearest hit per pixel of one frame.

        Returns the inverse depth ``(H, W)`` (0 where nothing was hit), the quad index ``(H, W)`` (-1) and
        the quads' pixel-space rows ``(Q, 3, 3)`` of ``(w, s * w, t * w)`` (rows of unseen quads are zero).
        """
        R, centre = T_world_cam[:3, :3], T_world_cam[:3, 3]
        height, width = self.camera.height, self.camera.width
        rows = np.zeros((len(self._origin), 3, 3))
        seen = np.flatnonzero(np.einsum("qi,qi->q", centre - self._origin, self._normal) > 1e-9)
        origin_c = (self._origin[seen] - centre) @ R
        normal_c = self._normal[seen] @ R
        dual_c = self._dual[seen] @ R
        w_row = normal_c / np.einsum("qi,qi->q", normal_c, origin_c)[:, None]
        s_row = dual_c[:, 0] - np.einsum("qi,qi->q", dual_c[:, 0], origin_c)[:, None] * w_row
        t_row = dual_c[:, 1] - np.einsum("qi,qi->q", dual_c[:, 1], origin_c)[:, None] * w_row
        rows[seen] = np.stack([w_row, s_row, t_row], axis=1) @ self._k_inv
        # |2s - 1| <= 1 and |2t - 1| <= 1 written as |(2s - 1) w| <= w, with a little slack.
        inside = (2.0 * rows[:, 1:] - rows[:, :1]) / (1.0 + INSIDE_SLACK)
        boxes = self._footprints(origin_c, self._edge_u[seen] @ R, self._edge_v[seen] @ R)

        inverse_depth = torch.zeros(height, width)
        index = torch.full((height, width), -1, dtype=torch.int64)
        for q, (x0, x1, y0, y1) in zip(seen.tolist(), boxes.tolist()):
            if x0 >= x1 or y0 >= y1:
                continue
            u, v = self._u[x0:x1], self._v[y0:y1]
            w = self._affine(rows[q, 0], u, v)
            a = self._affine(inside[q, 0], u, v).abs_()
            b = self._affine(inside[q, 1], u, v).abs_()
            w.masked_fill_(torch.maximum(a, b, out=a) > w, 0.0)
            best = inverse_depth[y0:y1, x0:x1]
            nearer = w > best
            torch.maximum(best, w, out=best)
            index[y0:y1, x0:x1].masked_fill_(nearer, q)
        return inverse_depth, index, rows

    @staticmethod
    def _affine(row: np.ndarray, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """``row[0] * u + row[1] * v + row[2]`` over the grid of ``u (w,)`` and ``v (h, 1)``. Shape: ``(h, w)``."""
        a, b, c = row.tolist()
        return (u * a) + (v * b + c)

    def _footprints(self, origin_c: np.ndarray, edge_u_c: np.ndarray, edge_v_c: np.ndarray) -> np.ndarray:
        """Pixel bounding boxes ``(Q, 4)`` as ``x0, x1, y0, y1`` (end exclusive, empty if x0 >= x1) of the
        quads' parts in front of the near plane."""
        cam = self.camera
        corners = origin_c[:, None] + np.stack([0 * edge_u_c, edge_u_c, edge_u_c + edge_v_c, edge_v_c], axis=1)
        following = np.roll(corners, -1, axis=1)
        z, z_next = corners[..., 2], following[..., 2]
        crossing = (z - NEAR_M) * (z_next - NEAR_M) < 0
        fraction = np.where(crossing, (NEAR_M - z) / np.where(crossing, z_next - z, 1.0), 0.0)
        points = np.concatenate([corners, corners + fraction[..., None] * (following - corners)], axis=1)
        valid = np.concatenate([z >= NEAR_M, crossing], axis=1)
        depth = np.where(valid, points[..., 2], 1.0)
        u = cam.fx * points[..., 0] / depth + cam.cx
        v = cam.fy * points[..., 1] / depth + cam.cy
        low = [np.floor(np.where(valid, c, np.inf).min(1)) - 1 for c in (u, v)]
        high = [np.ceil(np.where(valid, c, -np.inf).max(1)) + 2 for c in (u, v)]
        boxes = np.stack([low[0], high[0], low[1], high[1]], axis=1)
        limits = np.array([cam.width, cam.width, cam.height, cam.height])
        return np.clip(boxes, 0, limits).astype(np.int64)

    def _texture(self, inverse_depth: torch.Tensor, index: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
        """Shaded texture colour of every pixel of one frame. Shape: returns ``(C, H, W)``."""
        # Per quad: the (s * w, t * w) rows scaled by the tiling, then the atlas position of the texture.
        table = np.zeros((len(rows) + 1, 8))
        table[1:, 0:3] = rows[:, 1] * self._tiles[:, :1]
        table[1:, 3:6] = rows[:, 2] * self._tiles[:, 1:]
        table[1:, 6:8] = self._offsets
        coeffs = F.embedding(index + 1, torch.tensor(table, dtype=torch.float32))
        safe_w = inverse_depth.clamp_min(1e-30)  # misses have w = 0 and all-zero rows
        grid = torch.empty(index.shape + (2,))
        for axis in range(2):
            a, b, c = coeffs[..., 3 * axis], coeffs[..., 3 * axis + 1], coeffs[..., 3 * axis + 2]
            coord = torch.addcmul(c, a, self._u).addcmul_(b, self._v).div_(safe_w)
            coord.sub_(coord.floor())  # repeat the tile
            torch.add(coeffs[..., 6 + axis], coord, alpha=float(self._texel_scale[axis]), out=grid[..., axis])
        colour = F.grid_sample(self._atlas, grid[None], mode="bilinear", padding_mode="border",
                               align_corners=True)[0]
        return colour.mul_(self._shade_table.index_select(0, (index + 1).view(-1)).view(index.shape))


def lamp_positions(room_min_xyz, room_max_xyz, spacing_m: float, below_ceiling_m: float = 0.3) -> np.ndarray:
    """Lamps on a regular grid ``spacing_m`` apart, centred in the room, ``below_ceiling_m`` under its ceiling.

    Shape: returns ``(L, 3)`` world frame (``(0, 3)`` when ``spacing_m`` is 0: even light).
    """
    if spacing_m <= 0:
        return np.zeros((0, 3))
    lo, hi = np.asarray(room_min_xyz, float), np.asarray(room_max_xyz, float)
    axes = []
    for k in range(2):
        count = max(1, int(np.floor((hi[k] - lo[k]) / spacing_m)))
        centre = 0.5 * (lo[k] + hi[k])
        axes.append(centre + (np.arange(count) - (count - 1) / 2) * spacing_m)
    gx, gy = np.meshgrid(*axes, indexing="ij")
    z = max(lo[2] + 0.5 * (hi[2] - lo[2]), hi[2] - below_ceiling_m)
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """``(B, C, H, W)`` float [0, 1] -> ``(B, H, W)`` (C = 1) or ``(B, H, W, 3)`` (C = 3) uint8, rounded."""
    if image.ndim != 4 or image.shape[1] not in (1, 3):
        raise ShapeError(f"to_uint8: expected (B, 1 or 3, H, W), got {tuple(image.shape)}")
    pixels = (image.detach().clamp(0.0, 1.0) * 255.0).round_().to(torch.uint8).cpu().numpy()
    return pixels[:, 0] if pixels.shape[1] == 1 else pixels.transpose(0, 2, 3, 1)


def visible_landmarks(landmarks: Landmarks, T_world_cam, camera: Camera, depth_map, tolerance_rel: float = 0.01,
                      quad_index_map=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The landmarks one camera sees: in front, inside the image, facing the camera, not occluded.

    Occlusion test: at the landmark's nearest pixel, the rendered depth must agree (within
    ``tolerance_rel`` relative) with the depth at which the ray through that pixel's centre meets the
    landmark's own tangent plane (which removes the error of rounding to the pixel on slanted surfaces).
    Within half a pixel of a silhouette that plane can pass close to the surface behind; give
    ``quad_index_map`` to also require that the pixel shows the landmark's own quad (exact).

    Args:
        landmarks: world points with normals.
        T_world_cam: ``(4, 4)`` camera -> world.
        camera: the pinhole that rendered ``depth_map``.
        depth_map: ``(H, W)`` z-depth, numpy or torch (``RenderOutput.depth[b]``).
        quad_index_map: optional ``(H, W)`` quad index (``RenderOutput.quad_index[b]``).

    Returns:
        indices ``(K,)`` int64 into ``landmarks``, uv ``(K, 2)`` float pixel positions, depth ``(K,)`` z-depth.
    """
    T = np.asarray(_numpy(T_world_cam), float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ShapeError(f"visible_landmarks: T_world_cam must be a finite (4, 4) pose, got shape {T.shape}")
    depth_map = _numpy(depth_map)
    if depth_map.shape != (camera.height, camera.width):
        raise ShapeError(f"visible_landmarks: depth_map must be ({camera.height}, {camera.width}), "
                         f"got {depth_map.shape}")
    if quad_index_map is not None:
        quad_index_map = _numpy(quad_index_map)
        if quad_index_map.shape != depth_map.shape:
            raise ShapeError(f"visible_landmarks: quad_index_map must be {depth_map.shape}, "
                             f"got {quad_index_map.shape}")
    R, centre = T[:3, :3], T[:3, 3]
    points = (landmarks.positions_xyz - centre) @ R
    normals = landmarks.normals_xyz @ R
    z = points[:, 2]
    in_front = z > NEAR_M
    safe_z = np.where(in_front, z, 1.0)
    uv = np.stack([camera.fx * points[:, 0] / safe_z + camera.cx, camera.fy * points[:, 1] / safe_z + camera.cy], 1)
    pixel = np.floor(uv + 0.5).astype(np.int64)
    inside = (pixel[:, 0] >= 0) & (pixel[:, 0] < camera.width) & (pixel[:, 1] >= 0) & (pixel[:, 1] < camera.height)
    facing = np.einsum("ni,ni->n", normals, points) < 0
    candidate = np.flatnonzero(in_front & inside & facing)
    px = pixel[candidate]
    ray = np.stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy, np.ones(len(px))], 1)
    n = normals[candidate]
    with np.errstate(divide="ignore", invalid="ignore"):
        plane_depth = np.einsum("ni,ni->n", n, points[candidate]) / np.einsum("ni,ni->n", n, ray)
    rendered = depth_map[px[:, 1], px[:, 0]].astype(float)
    agree = (plane_depth > 0) & (np.abs(rendered - plane_depth) <= tolerance_rel * plane_depth)
    if quad_index_map is not None:
        agree &= quad_index_map[px[:, 1], px[:, 0]] == landmarks.quad_index[candidate]
    keep = candidate[agree]
    return keep.astype(np.int64), uv[keep], z[keep]
