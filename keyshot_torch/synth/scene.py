"""The synthetic world's geometry: a closed room of textured quads with clutter boxes and items.

World frame: z up, the floor at ``room_min_xyz[2]``. Every quad is one-sided: its normal
``unit(edge_u x edge_v)`` points to the side a camera inside the room sees (room surfaces face inward,
box and item faces outward). A quad shows its texture ``tiles_uv`` times along ``(edge_u, edge_v)``; the
room's surfaces are tiled so that a texel stays about :data:`ROOM_TEXEL_M` wide, boxes and items show their
texture once per face.

The dataclasses hold numpy arrays, so they compare by identity (``eq=False``); compare fields explicitly.
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError, ShapeError
from ..files import write_atomic, write_text_atomic
from ..types import _check_array
from . import textures as tex
from .config import HandheldConfig, SceneConfig
from .photo_textures import paint_plain

KINDS = ("wall", "floor", "ceiling", "box", "item")
ROOM_TEXEL_M = 0.008
ORBIT_CLEARANCE_M = 0.35  # free space between an item's orbit circle and a wall or box
KEEP_CLEAR_M = 0.5  # free space around points (e.g. a real trajectory) that objects must not block
SCENE_JSON, TEXTURES_NPZ = "scene.json", "textures.npz"


def _vec3(name: str, value) -> np.ndarray:
    """A read-only float copy of a finite 3-vector."""
    array = np.array(value, dtype=float)
    _check_array(name, array, (3,))
    if not np.all(np.isfinite(array)):
        raise ShapeError(f"{name}: expected finite values, got {array.tolist()}")
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class Quad:
    """A parallelogram ``origin + s * edge_u + t * edge_v`` for ``s, t`` in [0, 1].

    Attributes:
        origin, edge_u, edge_v: ``(3,)`` world frame, metres.
        texture_id: index into :attr:`Scene.textures`.
        kind: one of :data:`KINDS`.
        item: the item id for kind ``"item"``, else None.
        tiles_uv: how many times the texture repeats along ``edge_u`` and ``edge_v``.
    """

    origin: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    texture_id: int
    kind: str
    item: int | None = None
    tiles_uv: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self):
        for name in ("origin", "edge_u", "edge_v"):
            object.__setattr__(self, name, _vec3(f"Quad.{name}", getattr(self, name)))
        if self.kind not in KINDS:
            raise InputError(f"Quad.kind: expected one of {KINDS}, got {self.kind!r}")
        if (self.kind == "item") != (self.item is not None):
            raise InputError(f"Quad.item: an item id is required exactly for kind 'item' (kind {self.kind!r}, "
                             f"item {self.item!r})")
        if np.linalg.norm(np.cross(self.edge_u, self.edge_v)) <= 1e-12:
            raise InputError("Quad.edge_u, Quad.edge_v: expected two non-parallel, non-zero edges")
        object.__setattr__(self, "tiles_uv", (float(self.tiles_uv[0]), float(self.tiles_uv[1])))

    @property
    def normal(self) -> np.ndarray:
        """``(3,)`` unit normal, towards the visible side."""
        n = np.cross(self.edge_u, self.edge_v)
        return n / np.linalg.norm(n)

    @property
    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.edge_u, self.edge_v)))

    @property
    def center(self) -> np.ndarray:
        return self.origin + 0.5 * (self.edge_u + self.edge_v)

    def to_json_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "edge_u": self.edge_u.tolist(), "edge_v": self.edge_v.tolist(),
                "texture_id": self.texture_id, "kind": self.kind, "item": self.item,
                "tiles_uv": list(self.tiles_uv)}


@dataclass(frozen=True, eq=False)
class Item:
    """An item: a box of ``size_xyz`` standing on the floor, centred at ``center_xyz``. Shape: ``(3,)`` each."""

    id: int
    center_xyz: np.ndarray
    size_xyz: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "center_xyz", _vec3("Item.center_xyz", self.center_xyz))
        object.__setattr__(self, "size_xyz", _vec3("Item.size_xyz", self.size_xyz))

    def to_json_dict(self) -> dict:
        return {"id": self.id, "center_xyz": self.center_xyz.tolist(), "size_xyz": self.size_xyz.tolist()}


@dataclass(frozen=True, eq=False)
class Scene:
    """Textured quads, the items among them and the room bounds.

    Shape:
        textures: ``(T, S, S, 3)`` uint8 RGB; row index follows ``t`` (``edge_v``), column ``s`` (``edge_u``).
        room_min_xyz, room_max_xyz: ``(3,)``.
    """

    quads: tuple[Quad, ...]
    textures: np.ndarray
    items: tuple[Item, ...]
    room_min_xyz: np.ndarray
    room_max_xyz: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "quads", tuple(self.quads))
        object.__setattr__(self, "items", tuple(self.items))
        object.__setattr__(self, "room_min_xyz", _vec3("Scene.room_min_xyz", self.room_min_xyz))
        object.__setattr__(self, "room_max_xyz", _vec3("Scene.room_max_xyz", self.room_max_xyz))
        _check_array("Scene.textures", self.textures, (-1, -1, -1, 3), np.uint8)
        if self.textures.shape[1] != self.textures.shape[2]:
            raise ShapeError(f"Scene.textures: expected square textures (T, S, S, 3), got {self.textures.shape}")
        if not self.quads:
            raise InputError("Scene.quads: expected at least one quad")
        for i, quad in enumerate(self.quads):
            if not 0 <= quad.texture_id < len(self.textures):
                raise InputError(f"Scene.quads[{i}].texture_id: expected 0..{len(self.textures) - 1}, "
                                 f"got {quad.texture_id}")
        if np.any(self.room_max_xyz <= self.room_min_xyz):
            raise InputError(f"Scene.room_max_xyz: expected > room_min_xyz {self.room_min_xyz.tolist()} "
                             f"on every axis, got {self.room_max_xyz.tolist()}")

    def to_json_dict(self) -> dict:
        """The geometry as plain JSON types (textures are not included)."""
        return {"room_min_xyz": self.room_min_xyz.tolist(), "room_max_xyz": self.room_max_xyz.tolist(),
                "texture_shape": list(self.textures.shape),
                "quads": [q.to_json_dict() for q in self.quads],
                "items": [item.to_json_dict() for item in self.items]}

    @staticmethod
    def from_json_dict(d: dict, textures: np.ndarray) -> "Scene":
        """Inverse of :meth:`to_json_dict`. Raises InputError naming the missing or bad field."""
        where = "scene"
        try:
            where = "scene.quads"
            quads = []
            for i, q in enumerate(d["quads"]):
                where = f"scene.quads[{i}]"
                item = None if q["item"] is None else int(q["item"])
                quads.append(Quad(q["origin"], q["edge_u"], q["edge_v"], int(q["texture_id"]), str(q["kind"]),
                                  item, tuple(q["tiles_uv"])))
            items = []
            for i, it in enumerate(d["items"]):
                where = f"scene.items[{i}]"
                items.append(Item(int(it["id"]), it["center_xyz"], it["size_xyz"]))
            where = "scene"
            expected = tuple(d["texture_shape"])
            if tuple(textures.shape) != expected:
                raise ShapeError(f"textures: expected shape {expected} (scene.texture_shape), got {textures.shape}")
            return Scene(tuple(quads), textures, tuple(items), d["room_min_xyz"], d["room_max_xyz"])
        except KeyError as exc:
            raise InputError(f"{where}: missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, (InputError, ShapeError)):
                raise
            raise InputError(f"{where}: bad value ({exc})") from None

    def save(self, path_dir: str | Path) -> None:
        """Write ``scene.json`` and ``textures.npz`` into ``path_dir`` (created), each atomically."""
        path_dir = Path(path_dir)
        path_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path_dir / SCENE_JSON, json.dumps(self.to_json_dict(), indent=1))

        def write_textures(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, textures=self.textures)

        write_atomic(path_dir / TEXTURES_NPZ, write_textures)

    @staticmethod
    def load(path_dir: str | Path) -> "Scene":
        """Read a folder written by :meth:`save`. Raises InputError if missing, FormatError if malformed."""
        path_dir = Path(path_dir)
        json_path, npz_path = path_dir / SCENE_JSON, path_dir / TEXTURES_NPZ
        for path in (json_path, npz_path):
            if not path.is_file():
                raise InputError(f"{path}: scene file not found")
        try:
            d = json.loads(json_path.read_text())
        except json.JSONDecodeError as exc:
            raise FormatError(json_path, f"invalid JSON ({exc.msg})", exc.lineno) from None
        try:
            with np.load(npz_path) as npz:
                textures = npz["textures"]
        except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
            raise FormatError(npz_path, f"expected an .npz with a 'textures' array ({exc})") from None
        try:
            return Scene.from_json_dict(d, textures)
        except (InputError, ShapeError) as exc:
            raise FormatError(json_path, str(exc)) from None


@dataclass(frozen=True, eq=False)
class Landmarks:
    """Points on the scene's surfaces.

    Shape: ids ``(N,)`` int64; positions_xyz ``(N, 3)`` world; normals_xyz ``(N, 3)`` unit, world;
    quad_index ``(N,)`` int64 index into :attr:`Scene.quads`.
    """

    ids: np.ndarray
    positions_xyz: np.ndarray
    normals_xyz: np.ndarray
    quad_index: np.ndarray

    def __post_init__(self):
        n = len(self.ids)
        _check_array("Landmarks.ids", self.ids, (n,), np.int64)
        _check_array("Landmarks.positions_xyz", self.positions_xyz, (n, 3))
        _check_array("Landmarks.normals_xyz", self.normals_xyz, (n, 3))
        _check_array("Landmarks.quad_index", self.quad_index, (n,), np.int64)

    def __len__(self) -> int:
        return len(self.ids)


def sample_landmarks(scene: Scene, per_m2: float, max_count: int, rng: np.random.Generator) -> Landmarks:
    """Sample ``min(max_count, round(area * per_m2))`` points uniformly over all quads (area-proportional).

    Each point carries its quad's normal; ids are ``0..N-1`` in sampling order.
    """
    if per_m2 < 0 or max_count < 0:
        raise InputError(f"sample_landmarks: per_m2 and max_count must be >= 0, got {per_m2}, {max_count}")
    areas = np.array([q.area for q in scene.quads])
    n = int(min(max_count, round(areas.sum() * per_m2)))
    quad_index = rng.choice(len(areas), size=n, p=areas / areas.sum()).astype(np.int64)
    st = rng.random((n, 2))
    origin = np.array([q.origin for q in scene.quads])[quad_index]
    edge_u = np.array([q.edge_u for q in scene.quads])[quad_index]
    edge_v = np.array([q.edge_v for q in scene.quads])[quad_index]
    normals = np.array([q.normal for q in scene.quads])[quad_index]
    positions = origin + st[:, :1] * edge_u + st[:, 1:] * edge_v
    return Landmarks(np.arange(n, dtype=np.int64), positions, normals.reshape(n, 3), quad_index)


# ---------------------------------------------------------------------------------------------------------
# Room generation


def box_faces(min_xyz: np.ndarray, max_xyz: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The six faces ``"+x", "-x", "+y", "-y", "+z", "-z"`` of an axis-aligned box as outward
    ``(origin, edge_u, edge_v)``; side faces have ``edge_u`` horizontal and ``edge_v`` up."""
    lo, hi = np.asarray(min_xyz, float), np.asarray(max_xyz, float)
    dx, dy, dz = np.diag(hi - lo)
    return {
        "+x": (np.array([hi[0], lo[1], lo[2]]), dy, dz),
        "-x": (np.array([lo[0], hi[1], lo[2]]), -dy, dz),
        "+y": (np.array([hi[0], hi[1], lo[2]]), -dx, dz),
        "-y": (lo.copy(), dx, dz),
        "+z": (np.array([lo[0], lo[1], hi[2]]), dx, dy),
        "-z": (np.array([lo[0], hi[1], lo[2]]), dx, -dy),
    }


def _rect_distance(rect_min_xy: np.ndarray, rect_max_xy: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
    """Distance from points ``(N, 2)`` to an axis-aligned rectangle (0 inside). Shape: ``(N,)``."""
    gap = np.maximum(np.maximum(rect_min_xy - points_xy, points_xy - rect_max_xy), 0.0)
    return np.hypot(gap[:, 0], gap[:, 1])


def _blocked(rect_min_xy, rect_max_xy, top_z: float, keep_clear_xyz: np.ndarray) -> int:
    """How many keep-clear points an object of this footprint and height would block."""
    if len(keep_clear_xyz) == 0:
        return 0
    near = _rect_distance(rect_min_xy, rect_max_xy, keep_clear_xyz[:, :2]) < KEEP_CLEAR_M
    return int(np.sum(near & (keep_clear_xyz[:, 2] < top_z + KEEP_CLEAR_M)))


def _place_items(n: int, rng, lo, hi, orbit_radius_m: float, keep_clear_xyz) -> list[Item]:
    """Items spread apart (greedy farthest candidate), an orbit's width from the walls where possible."""
    extent = hi - lo
    half = extent[:2] / 2
    items, centres = [], []
    for i in range(n):
        footprint = rng.uniform(0.4, 0.7, size=2) * np.minimum(1.0, extent[:2] / 6.0)
        height = rng.uniform(0.5, 1.2) * min(1.0, extent[2] / 3.0)
        margin = np.maximum(np.minimum(orbit_radius_m + ORBIT_CLEARANCE_M, 0.75 * half), footprint / 2 + 0.05)
        margin = np.minimum(margin, half - 1e-3)
        candidates = rng.uniform(lo[:2] + margin, hi[:2] - margin, size=(256, 2))
        spread = (np.min(np.linalg.norm(candidates[:, None] - np.array(centres)[None], axis=2), axis=1)
                  if centres else np.zeros(len(candidates)))
        blocked = np.array([_blocked(c - footprint / 2, c + footprint / 2, lo[2] + height, keep_clear_xyz)
                            for c in candidates])
        best = candidates[int(np.argmax(spread - 1e3 * blocked))]
        centres.append(best)
        size = np.array([footprint[0], footprint[1], height])
        items.append(Item(i, np.array([best[0], best[1], lo[2] + height / 2]), size))
    return items


def _place_boxes(n: int, rng, lo, hi, items: list[Item], orbit_radius_m: float, keep_clear_xyz):
    """Clutter boxes against the walls, away from each other and from the items' orbit circles.

    Returns a list of ``(min_xyz, max_xyz)``.
    """
    extent = hi - lo
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    item_xy = np.array([it.center_xyz[:2] for it in items]).reshape(-1, 2)
    for _ in range(n):
        best, best_penalty = None, np.inf
        for _ in range(64):
            side = int(rng.integers(4))
            along, across = (0, 1) if side < 2 else (1, 0)
            size = np.empty(3)
            size[along] = rng.uniform(0.4, 1.2) * min(1.0, 0.4 * extent[along] / 1.2)
            size[across] = rng.uniform(0.3, 0.6) * min(1.0, 0.25 * extent[across] / 0.6)
            size[2] = rng.uniform(0.3, 1.2) * min(1.0, 0.6 * extent[2] / 1.2)
            box_lo = np.array(lo, float)
            box_lo[along] = rng.uniform(lo[along], hi[along] - size[along])
            gap = rng.uniform(0.03, 0.2)
            box_lo[across] = lo[across] + gap if side % 2 == 0 else hi[across] - gap - size[across]
            box_hi = box_lo + size
            penalty = _blocked(box_lo[:2], box_hi[:2], box_hi[2], keep_clear_xyz) * 100.0
            if len(item_xy):
                need = orbit_radius_m + 0.3 - _rect_distance(box_lo[:2], box_hi[:2], item_xy)
                penalty += np.sum(np.maximum(need, 0.0))
            for other_lo, other_hi in boxes:
                overlap = np.minimum(box_hi[:2], other_hi[:2]) + 0.1 - np.maximum(box_lo[:2], other_lo[:2])
                penalty += 10.0 * np.prod(np.maximum(overlap, 0.0))
            if penalty < best_penalty:
                best, best_penalty = (box_lo, box_hi), penalty
            if penalty == 0:
                break
        boxes.append(best)
    return boxes


def _tiles(edge: np.ndarray, texture_px: int) -> float:
    return float(max(1, round(np.linalg.norm(edge) / (texture_px * ROOM_TEXEL_M))))


def build_room_scene(config: SceneConfig, rng: np.random.Generator, room_min_xyz=None, room_max_xyz=None, *,
                     orbit_radius_m: float = HandheldConfig.orbit_radius_m, keep_clear_xyz: np.ndarray | None = None,
                     photos=None) -> Scene:
    """A closed room (4 walls, floor, ceiling) with ``config.n_boxes`` boxes and ``config.n_items`` items.

    The room is ``config.room_size_m`` centred at the origin in x, y with the floor at z = 0, unless both
    bounds are given. Items stand on the floor, spread apart and ``orbit_radius_m`` plus a clearance away
    from the walls (clamped in small rooms); boxes stand near the walls, outside the items' orbit circles
    where possible. ``keep_clear_xyz`` ``(N, 3)`` are points (a trajectory) no object may block. Each quad
    gets its own texture; the faces of one item share its dominant hue and pattern. Deterministic in rng.
    ``photos`` (a :class:`~keyshot_torch.synth.photo_textures.PhotoLibrary`): room and box surfaces are cut
    from its photographs instead of the procedural textures. ``config.plain_share`` of every room surface's
    texture is painted plain.
    """
    if (room_min_xyz is None) != (room_max_xyz is None):
        raise InputError("build_room_scene: give both room_min_xyz and room_max_xyz, or neither")
    if room_min_xyz is None:
        size = np.asarray(config.room_size_m, float)
        lo, hi = np.array([-size[0] / 2, -size[1] / 2, 0.0]), np.array([size[0] / 2, size[1] / 2, size[2]])
    else:
        lo, hi = _vec3("room_min_xyz", room_min_xyz), _vec3("room_max_xyz", room_max_xyz)
    if np.any(hi - lo <= 0.5):
        raise InputError(f"build_room_scene: room must be larger than 0.5 m on every axis, got {hi - lo}")
    if config.n_items < 0 or config.n_boxes < 0 or config.texture_px < 8:
        raise InputError(f"SceneConfig: n_items, n_boxes >= 0 and texture_px >= 8 expected, got {config}")
    keep_clear = np.zeros((0, 3)) if keep_clear_xyz is None else np.asarray(keep_clear_xyz, float).reshape(-1, 3)
    px = config.texture_px

    items = _place_items(config.n_items, rng, lo, hi, orbit_radius_m, keep_clear)
    boxes = _place_boxes(config.n_boxes, rng, lo, hi, items, orbit_radius_m, keep_clear)

    quads: list[Quad] = []
    images: list[np.ndarray] = []

    def add(origin, edge_u, edge_v, kind, image, item=None, tiled=False):
        tiles = (_tiles(edge_u, px), _tiles(edge_v, px)) if tiled else (1.0, 1.0)
        quads.append(Quad(origin, edge_u, edge_v, len(images), kind, item, tiles))
        images.append(tex.to_uint8(image))

    room_kind = {"+z": "ceiling", "-z": "floor"}
    for name, (origin, edge_u, edge_v) in box_faces(lo, hi).items():
        kind = room_kind.get(name, "wall")
        # Facing inward: walk edge_u backwards, so edge_v stays up on the walls.
        image = tex.room_texture(rng, px, kind) if photos is None else photos.crop(rng, px)
        add(origin + edge_u, -edge_u, edge_v, kind, paint_plain(rng, image, config.plain_share), tiled=True)
    for box_lo, box_hi in boxes:
        hue = rng.uniform()
        for name, (origin, edge_u, edge_v) in box_faces(box_lo, box_hi).items():
            if name != "-z":
                add(origin, edge_u, edge_v, "box", tex.box_texture(rng, px, hue + rng.uniform(-0.03, 0.03))
                    if photos is None else photos.crop(rng, px))
    first_hue, first_pattern = rng.uniform(), int(rng.integers(len(tex.ITEM_PATTERNS)))
    for item in items:
        hue = first_hue + item.id / max(1, len(items))
        pattern = tex.ITEM_PATTERNS[(first_pattern + item.id) % len(tex.ITEM_PATTERNS)]
        half = item.size_xyz / 2
        faces = box_faces(item.center_xyz - half, item.center_xyz + half)
        for name, (origin, edge_u, edge_v) in faces.items():
            if name != "-z":
                add(origin, edge_u, edge_v, "item", tex.item_texture(rng, px, hue, pattern), item=item.id)
    return Scene(tuple(quads), np.stack(images), tuple(items), lo, hi)
