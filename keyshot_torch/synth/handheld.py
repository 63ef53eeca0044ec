"""A scripted hand-held investigation of the items in a room, with per-frame labels.

The camera is the body (``T_body_cam = I``; x right, y down, z = viewing direction). A script is a list of
steps ``"kind:item:seconds"``:

* ``orbit``: circle the item at ``orbit_radius_m`` looking at its centre, over an arc of about 120-170
  degrees on the room side of the item;
* ``approach``: walk towards the item's orbit, looking at it;
* ``transit``: walk to where the next step starts, looking ahead and slightly up at the walls (so no item
  sits in the middle of the view); item ``-``;
* ``pan``: stand and turn (across the item, or 90 degrees when the item is ``-``);
* ``hold``: stand still and look at the item (or on, where the camera was looking, with ``-``): only the hand
  shake moves the view;
* ``revisit``: orbit an item seen in an earlier step again, on nearly the same arc.

Every step starts and ends at rest (eased progress) and the view turns smoothly (1.5 s) into each new step;
a transit or pan without an item that leads to an item already turns to it in its last 1.5 s, so item steps
see their item from their first frame. A hand shake of 1-4 Hz is added on top. The poses are sampled at
100 Hz and fitted with a C2 spline (knots every 0.05 s, fine enough for the shake).

Choices: arcs face the room centre and shrink, rotate or narrow until they keep 0.3 m from the walls and
0.5 m from every item's footprint (in a scene with no free arc the least bad one is used, clamped to the
room); walks follow a quadratic Bezier bent around items; the camera stands ``camera_height_m`` above the
floor without roll (the shake adds a little).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from ..errors import InputError
from ..geometry import so3_exp_batch
from .config import HandheldConfig
from .trajectory import ContinuousTrajectory, cut_labels

__all__ = ["ItemLike", "Step", "cut_labels", "default_script", "handheld_investigation", "parse_script"]

KINDS = ("orbit", "pan", "approach", "transit", "revisit", "hold")
WALL_CLEARANCE_M = 0.3
ITEM_CLEARANCE_M = 0.5
PLAN_MARGIN_M = 0.05  # on top of both clearances, for the shake and the spline fit
DEFAULT_SECONDS = {"approach": 3.0, "orbit": 8.0, "transit": 4.0, "revisit": 6.0}
SAMPLE_HZ = 100.0
KNOT_SPACING_S = 0.05
TRANSIT_PITCH_DEG = 10.0
PAN_SWEEP_DEG = 90.0
PAN_ITEM_SWEEP_DEG = 50.0
APPROACH_SPEED_M_S = 0.4
BLEND_S = 1.5


class ItemLike(Protocol):
    """What the investigation needs of a scene item: a box standing on the floor."""

    id: int
    center_xyz: np.ndarray
    size_xyz: np.ndarray


@dataclass(frozen=True)
class Step:
    """One parsed script step; ``text`` is the step as written, for error messages."""

    kind: str
    item: int | None
    seconds: float
    text: str


def default_script(items: Sequence[ItemLike]) -> tuple[str, ...]:
    """Approach and orbit every item in turn, with transits between, then transit and revisit the first.

    A transit takes 1.3 s per metre between the two items' centres (at least 4 s): a walk, not a run.
    """
    if not items:
        raise InputError("handheld.script: the default investigation needs at least one item, the scene has none")

    def transit(a: ItemLike, b: ItemLike) -> str:
        distance = float(np.linalg.norm(np.subtract(a.center_xyz, b.center_xyz)[:2]))
        return f"transit:-:{max(DEFAULT_SECONDS['transit'], round(1.3 * distance, 1)):g}"

    steps: list[str] = []
    for k, item in enumerate(items):
        if k:
            steps.append(transit(items[k - 1], item))
        steps.append(f"approach:{item.id}:{DEFAULT_SECONDS['approach']:g}")
        steps.append(f"orbit:{item.id}:{DEFAULT_SECONDS['orbit']:g}")
    steps += [transit(items[-1], items[0]), f"revisit:{items[0].id}:{DEFAULT_SECONDS['revisit']:g}"]
    return tuple(steps)


def parse_script(script: Sequence[str], item_ids: Sequence[int]) -> list[Step]:
    """Parse and check ``"kind:item:seconds"`` steps; raises InputError naming the offending step."""
    steps: list[Step] = []
    seen: set[int] = set()
    for n, text in enumerate(script):
        where = f"handheld.script[{n}] {text!r}"
        parts = str(text).split(":")
        if len(parts) != 3:
            raise InputError(f"{where}: expected 'kind:item:seconds'")
        kind, item_text, seconds_text = (p.strip() for p in parts)
        if kind not in KINDS:
            raise InputError(f"{where}: unknown kind {kind!r}, expected one of {', '.join(KINDS)}")
        try:
            seconds = float(seconds_text)
        except ValueError:
            raise InputError(f"{where}: seconds {seconds_text!r} is not a number") from None
        if not seconds > 0 or not np.isfinite(seconds):
            raise InputError(f"{where}: expected seconds > 0, got {seconds_text}")
        item = None
        if item_text != "-":
            try:
                item = int(item_text)
            except ValueError:
                raise InputError(f"{where}: item {item_text!r} is not an item id or '-'") from None
            if item not in item_ids:
                raise InputError(f"{where}: unknown item id {item}, the scene has {sorted(item_ids)}")
        if item is None and kind in ("orbit", "approach", "revisit"):
            raise InputError(f"{where}: {kind} needs an item id")
        if item is not None and kind == "transit":
            raise InputError(f"{where}: transit looks at no item, expected '-'")
        if kind == "revisit" and item not in seen:
            raise InputError(f"{where}: item {item} was not seen in an earlier step")
        if item is not None:
            seen.add(item)
        steps.append(Step(kind, item, seconds, str(text)))
    if not steps:
        raise InputError("handheld.script: expected at least one step")
    return steps


# ------------------------------------------------------------------------------------------------ free space
class _FreeSpace:
    """Where the camera may stand: inside the room minus the wall clearance, away from every footprint."""

    def __init__(self, room_min_xyz, room_max_xyz, footprints: list[tuple[np.ndarray, np.ndarray]]):
        margin = WALL_CLEARANCE_M + PLAN_MARGIN_M
        self.lo = np.asarray(room_min_xyz, float)[:2] + margin
        self.hi = np.asarray(room_max_xyz, float)[:2] - margin
        self.footprints = footprints  # (centre_xy, half_size_xy)

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Signed distance to the nearest forbidden place (>= 0 is allowed). Shape: ``(M, 2)`` -> ``(M,)``."""
        xy = np.atleast_2d(xy)
        d = np.minimum(xy - self.lo, self.hi - xy).min(1)
        for centre, half in self.footprints:
            outside = np.linalg.norm(np.maximum(np.abs(xy - centre) - half, 0.0), axis=1)
            d = np.minimum(d, outside - ITEM_CLEARANCE_M - PLAN_MARGIN_M)
        return d

    def random_point(self, rng: np.random.Generator, away_from: np.ndarray, min_distance: float) -> np.ndarray:
        candidates = rng.uniform(self.lo, self.hi, size=(256, 2))
        ok = (self.clearance(candidates) >= 0) & (np.linalg.norm(candidates - away_from, axis=1) >= min_distance)
        return candidates[np.argmax(ok)] if ok.any() else away_from.copy()


@dataclass(frozen=True)
class _Arc:
    """An orbit: the camera on a circle of ``radius`` around ``centre_xy`` between two angles."""

    centre_xy: np.ndarray
    radius: float
    angles: tuple[float, float]
    target_xyz: np.ndarray

    def point(self, angle: float) -> np.ndarray:
        return self.centre_xy + self.radius * np.array([np.cos(angle), np.sin(angle)])

    def entry_exit(self, near_xy: np.ndarray) -> tuple[float, float]:
        """The arc's two end angles, the one nearer ``near_xy`` first."""
        a, b = self.angles
        if np.linalg.norm(self.point(b) - near_xy) < np.linalg.norm(self.point(a) - near_xy):
            a, b = b, a
        return a, b


def _plan_arc(item: ItemLike, free: _FreeSpace, radius: float, room_centre_xy: np.ndarray,
              rng: np.random.Generator) -> _Arc:
    """The widest feasible arc facing the room centre; falls back to the least bad candidate."""
    centre = np.asarray(item.center_xyz, float)
    facing = np.arctan2(*(room_centre_xy - centre[:2])[::-1])
    span = np.radians(rng.uniform(130.0, 170.0))
    best, best_score = None, -np.inf
    for scale in (1.0, 0.85, 0.7, 0.55, 1.25, 1.5):
        for width in (span, np.radians(120.0), np.radians(90.0)):
            for offset in np.radians([0, 20, -20, 40, -40, 60, -60, 90, -90, 120, -120, 180]):
                a = facing + offset - width / 2
                angles = np.linspace(a, a + width, 32)
                xy = centre[:2] + scale * radius * np.c_[np.cos(angles), np.sin(angles)]
                score = free.clearance(xy).min()
                if score >= 0:
                    return _Arc(centre[:2], scale * radius, (a, a + width), centre)
                if score > best_score:
                    best, best_score = _Arc(centre[:2], scale * radius, (a, a + width), centre), score
    return best


def _bezier(a: np.ndarray, via: np.ndarray, b: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic Bezier points and tangents. Shape: ``(2,)`` x3, ``(M,)`` -> ``(M, 2)``, ``(M, 2)``."""
    s = s[:, None]
    points = (1 - s) ** 2 * a + 2 * s * (1 - s) * via + s**2 * b
    tangents = 2 * (1 - s) * (via - a) + 2 * s * (b - via)
    return points, tangents


def _route(a: np.ndarray, b: np.ndarray, free: _FreeSpace) -> np.ndarray:
    """The control point of a free quadratic Bezier from a to b (straight when possible)."""
    mid = 0.5 * (a + b)
    direction = b - a
    normal = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction), 1e-9)
    s = np.linspace(0.05, 0.95, 40)
    best, best_score = mid, -np.inf
    for bend in (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0):
        via = mid + bend * normal
        score = free.clearance(_bezier(a, via, b, s)[0]).min()
        if score >= 0:
            return via
        if score > best_score:
            best, best_score = via, score
    return best


# ------------------------------------------------------------------------------------------------ segments
@dataclass
class _Segment:
    """One step as functions of its eased progress s in [0, 1]: camera position, and viewing direction given
    the (possibly blended) position."""

    step: Step
    position: Callable[[np.ndarray], np.ndarray]  # s (M,) -> (M, 3)
    forward: Callable[[np.ndarray, np.ndarray], np.ndarray]  # s (M,), positions (M, 3) -> (M, 3)


def _direction(yaw, pitch) -> np.ndarray:
    yaw, pitch = np.broadcast_arrays(np.asarray(yaw, float), np.asarray(pitch, float))
    return np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)


def _yaw_pitch(forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and elevation of viewing directions. Shape: ``(..., 3)`` -> two ``(...)``."""
    forward = np.asarray(forward, float)
    return (np.arctan2(forward[..., 1], forward[..., 0]),
            np.arctan2(forward[..., 2], np.linalg.norm(forward[..., :2], axis=-1)))


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _look_rotations(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """``R_world_cam`` looking along (yaw, pitch) with x horizontal (no roll). Shape: ``(M,)`` x2 -> ``(M, 3, 3)``."""
    z = _direction(yaw, pitch)
    x = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], -1)
    return np.stack([x, np.cross(z, x), z], -1)


def _ease(x: np.ndarray) -> np.ndarray:
    """Quintic smoothstep: 0 -> 1 with zero first and second derivatives at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


class _Planner:
    """Turns parsed steps into segments, walking the script with the camera's current position."""

    def __init__(self, items: Sequence[ItemLike], room_min_xyz, room_max_xyz, config: HandheldConfig,
                 rng: np.random.Generator):
        self.items = {int(item.id): item for item in items}
        lo, hi = np.asarray(room_min_xyz, float), np.asarray(room_max_xyz, float)
        self.room_centre = 0.5 * (lo[:2] + hi[:2])
        self.height = float(np.clip(lo[2] + config.camera_height_m, lo[2] + WALL_CLEARANCE_M + PLAN_MARGIN_M,
                                    hi[2] - WALL_CLEARANCE_M - PLAN_MARGIN_M))
        footprints = [(np.asarray(i.center_xyz, float)[:2], 0.5 * np.asarray(i.size_xyz, float)[:2]) for i in items]
        self.free = _FreeSpace(lo, hi, footprints)
        self.config = config
        self.rng = rng
        self.arcs: dict[int, _Arc] = {}

    def arc(self, item: int) -> _Arc:
        if item not in self.arcs:
            self.arcs[item] = _plan_arc(self.items[item], self.free, self.config.orbit_radius_m, self.room_centre,
                                        self.rng)
        return self.arcs[item]

    def revisit_arc(self, item: int) -> _Arc:
        """The first arc, nudged a little: a similar but not identical viewpoint."""
        arc = self.arc(item)
        nudge = np.radians(self.rng.uniform(-8.0, 8.0, size=2))
        nudged = _Arc(arc.centre_xy, arc.radius * self.rng.uniform(0.95, 1.05),
                      (arc.angles[0] + nudge[0], arc.angles[1] + nudge[1]), arc.target_xyz)
        angles = np.linspace(*nudged.angles, 32)
        xy = nudged.centre_xy + nudged.radius * np.c_[np.cos(angles), np.sin(angles)]
        return nudged if self.free.clearance(xy).min() >= 0 else arc

    def approach_start(self, item: int, near_xy: np.ndarray, seconds: float) -> np.ndarray:
        """Where an approach of ``seconds`` towards the item's orbit entry begins."""
        arc = self.arc(item)
        entry = arc.point(arc.entry_exit(near_xy)[0])
        outward = (entry - arc.centre_xy) / np.linalg.norm(entry - arc.centre_xy)
        length = float(np.clip(APPROACH_SPEED_M_S * seconds, 0.6, 2.0))
        while length > 0.05:
            start = entry + length * outward
            if self.free.clearance(start[None])[0] >= 0:
                return start
            length *= 0.8
        return entry

    def goal_before(self, step: Step | None, arc: _Arc | None, here_xy: np.ndarray) -> np.ndarray:
        """Where a transit should end so that ``step`` (the next one, on ``arc`` if it orbits) can begin."""
        if step is None or step.item is None or step.kind == "transit":
            return self.free.random_point(self.rng, here_xy, 1.5)
        if step.kind == "approach":
            return self.approach_start(step.item, here_xy, step.seconds)
        arc = arc or self.arc(step.item)
        return arc.point(arc.entry_exit(here_xy)[0])

    def start_xy(self, steps: list[Step]) -> np.ndarray:
        first = steps[0]
        if first.kind == "approach":
            return self.approach_start(first.item, self.room_centre, first.seconds)
        if first.kind in ("orbit", "revisit"):
            arc = self.arc(first.item)
            return arc.point(arc.entry_exit(self.room_centre)[0])
        if self.free.clearance(self.room_centre[None])[0] >= 0:
            return self.room_centre.copy()
        return self.free.random_point(self.rng, self.room_centre, 0.0)

    def segments(self, steps: list[Step]) -> list[_Segment]:
        arcs = [self.arc(s.item) if s.kind == "orbit" else self.revisit_arc(s.item) if s.kind == "revisit" else None
                for s in steps]
        here = self.start_xy(steps)
        towards_centre = self.room_centre - here
        forward = np.r_[towards_centre, 0.0] if np.linalg.norm(towards_centre) > 1e-6 else np.r_[1.0, 0.0, 0.0]
        out = []
        for k, step in enumerate(steps):
            following = (steps[k + 1], arcs[k + 1]) if k + 1 < len(steps) else (None, None)
            segment = self.segment(step, arcs[k], following, here, forward)
            out.append(segment)
            end = np.ones(1)
            position = segment.position(end)
            here, forward = position[0, :2], segment.forward(end, position)[0]
        return out

    def segment(self, step: Step, arc: _Arc | None, following: tuple, here: np.ndarray,
                forward: np.ndarray) -> _Segment:
        h = self.height
        if step.kind in ("orbit", "revisit"):
            a, b = arc.entry_exit(here)

            def position(s):
                angles = a + s * (b - a)
                return np.c_[arc.centre_xy + arc.radius * np.c_[np.cos(angles), np.sin(angles)], np.full(len(s), h)]

            return _Segment(step, position, lambda s, P: arc.target_xyz - P)

        if step.kind == "hold":
            position = lambda s: np.tile(np.r_[here, h], (len(s), 1))  # noqa: E731
            if step.item is not None:
                target = np.asarray(self.items[step.item].center_xyz, float)
                return _Segment(step, position, lambda s, P: target - P)
            yaw0, pitch0 = (float(v) for v in _yaw_pitch(forward))
            return _Segment(step, position, lambda s, P: _direction(np.full(len(s), yaw0), np.full(len(s), pitch0)))

        if step.kind == "pan":
            yaw0 = float(_yaw_pitch(forward)[0])
            position = lambda s: np.tile(np.r_[here, h], (len(s), 1))  # noqa: E731
            if step.item is None:
                sweep = np.radians(PAN_SWEEP_DEG) * self.rng.choice([-1.0, 1.0])
                pitch = np.radians(TRANSIT_PITCH_DEG)
                return _Segment(step, position, lambda s, P: _direction(yaw0 + s * sweep, pitch))
            to_item = np.asarray(self.items[step.item].center_xyz, float) - np.r_[here, h]
            yaw_item, pitch_item = _yaw_pitch(to_item)
            half = np.radians(PAN_ITEM_SWEEP_DEG) / 2
            side = 1.0 if np.sin(yaw0 - yaw_item) >= 0 else -1.0  # start on the side the camera already faces
            return _Segment(step, position, lambda s, P: _direction(yaw_item + side * half * (1 - 2 * s), pitch_item))

        if step.kind == "approach":
            next_step, next_arc = following
            same = next_step is not None and next_step.item == step.item and next_arc is not None
            arc = next_arc if same else self.arc(step.item)
            goal = arc.point(arc.entry_exit(here)[0])
            target = arc.target_xyz
        else:  # transit
            goal = self.goal_before(*following, here)
            target = None
        via = _route(here, goal, self.free)
        straight = np.linalg.norm(goal - here) < 1e-3

        def position(s):
            points = np.tile(here, (len(s), 1)) if straight else _bezier(here, via, goal, s)[0]
            return np.c_[points, np.full(len(s), h)]

        if target is not None:
            return _Segment(step, position, lambda s, P: target - P)
        if straight:
            yaw0 = float(_yaw_pitch(forward)[0])
            pitch = np.radians(TRANSIT_PITCH_DEG)
            return _Segment(step, position, lambda s, P: _direction(np.full(len(s), yaw0), pitch))

        def ahead(s, P):
            tangent = _bezier(here, via, goal, s)[1]
            return _direction(np.arctan2(tangent[:, 1], tangent[:, 0]), np.radians(TRANSIT_PITCH_DEG))

        return _Segment(step, position, ahead)


# ------------------------------------------------------------------------------------------------ assembly
def _shake(t_s: np.ndarray, amplitude_std: float, falloff: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth shake: per axis one sinusoid in each of the bands 1-1.6, 1.6-2.5, 2.5-4 Hz, amplitudes
    ~ f^-falloff, scaled to a std of ``amplitude_std`` per axis.

    Shape: ``(M,)`` -> ``(M, 3)``.
    """
    edges = np.array([1.0, 1.6, 2.5, 4.0])
    freqs = rng.uniform(edges[:-1], edges[1:], size=(3, 3))
    phases = rng.uniform(0.0, 2 * np.pi, size=(3, 3))
    weights = freqs**-falloff
    weights *= amplitude_std / np.sqrt(0.5 * (weights**2).sum(1, keepdims=True))
    return np.einsum("ak,mak->ma", weights, np.sin(2 * np.pi * freqs[None] * t_s[:, None, None] + phases[None]))


def _sample_poses(segments: list[_Segment], t_s: np.ndarray, boundaries_s: np.ndarray, free: _FreeSpace
                  ) -> np.ndarray:
    """``T_world_cam`` of the (shake-free) script at ``t_s``.

    Each segment moves (if needed) and turns smoothly from where the previous one ended; the turn is done on
    heading and elevation, so the camera never rolls. A transit or pan without an item that leads to an item
    turns to the next segment's first view in its last moments, so that item segments see their item.
    """
    index = np.clip(np.searchsorted(boundaries_s, t_s, side="right") - 1, 0, len(segments) - 1)
    zero, one = np.zeros(1), np.ones(1)
    T = np.tile(np.eye(4), (len(t_s), 1, 1))
    P_prev = yaw_prev = pitch_prev = None
    for k, segment in enumerate(segments):
        sel = index == k
        duration = segment.step.seconds
        local = t_s[sel] - boundaries_s[k]
        turn_window = min(BLEND_S, 0.4 * duration)
        s = _ease(local / duration)
        P = segment.position(s)
        P_start = segment.position(zero)
        if P_prev is not None:
            jump = np.linalg.norm(P_prev - P_start[0])
            move_window = min(BLEND_S + jump / 0.5, 0.4 * duration)
            P = P + (1.0 - _ease(local / move_window))[:, None] * (P_prev - P_start[0])
            P_start = P_prev[None]
        yaw_start, pitch_start = _yaw_pitch(segment.forward(zero, P_start))
        yaw, pitch = _yaw_pitch(segment.forward(s, P))
        yaw = np.unwrap(np.r_[yaw_start, yaw])[1:]
        if P_prev is not None:
            keep = 1.0 - _ease(local / turn_window)
            yaw = yaw - keep * _wrap(yaw_start - yaw_prev)
            pitch = pitch - keep * (pitch_start - pitch_prev)
        P_end = segment.position(one)
        yaw_end, pitch_end = _yaw_pitch(segment.forward(one, P_end))
        following = segments[k + 1] if k + 1 < len(segments) else None
        if segment.step.item is None and following is not None and following.step.item is not None:
            yaw_next, pitch_next = _yaw_pitch(following.forward(zero, P_end))
            turn = _ease((local - (duration - turn_window)) / turn_window)
            yaw = yaw + turn * _wrap(yaw_next - yaw_end)
            pitch = pitch + turn * (pitch_next - pitch_end)
            yaw_end, pitch_end = yaw_next, pitch_next
        P_prev, yaw_prev, pitch_prev = P_end[0], yaw_end[0], pitch_end[0]
        # Where no free path exists (crowded scenes) at least stay inside the room.
        T[sel, :3, 3] = np.c_[np.clip(P[:, :2], free.lo, free.hi), P[:, 2]]
        T[sel, :3, :3] = _look_rotations(yaw, pitch)
    return T


def _labels(steps: list[Step], fps: float) -> dict:
    boundaries = np.concatenate([[0.0], np.cumsum([s.seconds for s in steps])])
    n_frames = int(round(boundaries[-1] * fps))
    starts = np.ceil(boundaries[:-1] * fps - 1e-9).astype(int)
    ends = np.append(starts[1:] - 1, n_frames - 1)
    segments = [{"start": int(a), "end": int(min(b, n_frames - 1)), "kind": step.kind, "item": step.item}
                for a, b, step in zip(starts, ends, steps) if a <= min(b, n_frames - 1)]
    revisits = []
    first_seen: dict[int, list[int]] = {}
    for k, seg in enumerate(segments):
        item = seg["item"]
        if item is None:
            continue
        if item not in first_seen:
            first_seen[item] = [seg["start"], seg["end"]]
        elif segments[k - 1]["item"] != item:  # seen before, and not in the run of segments just before
            revisits.append({"start": seg["start"], "end": seg["end"], "item": item, "first_seen": first_seen[item]})
        elif revisits and revisits[-1]["item"] == item and revisits[-1]["end"] == seg["start"] - 1:
            revisits[-1]["end"] = seg["end"]  # the revisit goes on in the next segment of the same item
    return {"frames": n_frames, "fps": float(fps), "segments": segments, "revisits": revisits}


def handheld_investigation(items: Sequence[ItemLike], room_min_xyz, room_max_xyz, config: HandheldConfig,
                           fps: float, rng: np.random.Generator, start_ns: int = 0
                           ) -> tuple[ContinuousTrajectory, dict]:
    """The camera trajectory ``T_world_cam`` of a scripted investigation, and its labels.

    Args:
        items: the scene's items (``id``, ``center_xyz``, ``size_xyz``), boxes on the floor.
        room_min_xyz, room_max_xyz: ``(3,)`` the room's corners, z up, floor at ``room_min_xyz[2]``.
        config: the script (empty: :func:`default_script`), orbit radius, camera height, shake.
        fps: frame rate of the labels; frame ``i`` is at ``start_ns + i / fps``.
        rng: every random choice (arc spans, pan directions, revisit nudges, shake).
        start_ns: time of the first pose.

    Returns:
        The trajectory and ``labels``: ``frames``, ``fps``, ``segments`` [{``start``, ``end`` (inclusive),
        ``kind``, ``item``}] covering every frame in order, and ``revisits`` [{``start``, ``end``, ``item``,
        ``first_seen``: [start, end] of the item's first segment}]: every segment of an item seen in an
        earlier, separate segment.
    """
    if not fps > 0:
        raise InputError(f"rig.fps: expected > 0, got {fps}")
    lo, hi = np.asarray(room_min_xyz, float), np.asarray(room_max_xyz, float)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi - lo <= 2 * (WALL_CLEARANCE_M + PLAN_MARGIN_M)):
        raise InputError(f"room bounds: expected (3,) corners with room_max - room_min > "
                         f"{2 * (WALL_CLEARANCE_M + PLAN_MARGIN_M)} m, got {lo} and {hi}")
    script = config.script or default_script(items)
    steps = parse_script(script, [int(item.id) for item in items])
    planner = _Planner(items, lo, hi, config, rng)
    segments = planner.segments(steps)

    boundaries = np.concatenate([[0.0], np.cumsum([s.seconds for s in steps])])
    t_s = np.linspace(0.0, boundaries[-1], int(round(boundaries[-1] * SAMPLE_HZ)) + 1)
    T = _sample_poses(segments, t_s, boundaries, planner.free)
    T[:, :3, 3] += _shake(t_s, config.shake_m, 2.0, rng)
    T[:, :3, :3] = T[:, :3, :3] @ so3_exp_batch(_shake(t_s, np.radians(config.shake_deg), 1.0, rng))
    t_ns = int(start_ns) + np.round(t_s * 1e9).astype(np.int64)
    traj = ContinuousTrajectory.from_samples(t_ns, T, knot_spacing_s=KNOT_SPACING_S)
    return traj, _labels(steps, fps)
