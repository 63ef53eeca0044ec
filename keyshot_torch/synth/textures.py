"""Procedural RGB textures for the synthetic room (numpy, deterministic in the Generator).

Room surfaces are tiled, so their textures are periodic (every layer wraps around the borders). Every
texture carries many small high-contrast shapes so that corner detectors (FAST / ORB) fire everywhere,
and its finest detail is a few texels wide so that bilinear sampling at a moderate minification does not
alias badly. Items get saturated, clearly different dominant hues and patterns; the room is muted.

All functions return float arrays in [0, 1]; :func:`to_uint8` converts at the edge.
"""
from __future__ import annotations

import colorsys

import numpy as np

ITEM_PATTERNS = ("checkers", "stripes", "dots", "camouflage")


def hsv(h: float, s: float, v: float) -> np.ndarray:
    """``(3,)`` RGB of a hue (wrapped to [0, 1)), saturation and value."""
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v))


def periodic_noise(rng: np.random.Generator, size: int, shortest_px: float, longest_px: float) -> np.ndarray:
    """Band-limited 1/f noise that wraps around both borders, scaled to about [0, 1].

    Shape: returns ``(size, size)``.
    """
    freq = np.fft.fftfreq(size)
    radius = np.hypot(freq[:, None], freq[None, :])
    band = (radius >= 1.0 / longest_px) & (radius <= 1.0 / shortest_px)
    gain = np.where(band, 1.0 / np.maximum(radius, 1e-9), 0.0)
    field = np.fft.ifft2(np.fft.fft2(rng.standard_normal((size, size))) * gain).real
    field = (field - field.mean()) / max(field.std(), 1e-12)
    return np.clip(0.5 + field / 5.0, 0.0, 1.0)


def stripes(rng: np.random.Generator, size: int, max_waves: int = 12, sharpness: float = 6.0) -> np.ndarray:
    """Periodic stripes along a random integer wave vector. Shape: ``(size, size)``."""
    kx, ky = 0, 0
    while kx == 0 and ky == 0:
        kx, ky = rng.integers(-max_waves, max_waves + 1, size=2)
    y, x = np.mgrid[0:size, 0:size] / size
    wave = np.sin(2 * np.pi * (kx * x + ky * y) + rng.uniform(0, 2 * np.pi))
    return 0.5 + 0.5 * np.tanh(sharpness * wave)


def checkers(rng: np.random.Generator, size: int) -> np.ndarray:
    """Periodic checkerboard with an even number of cells per side. Shape: ``(size, size)``."""
    cells = int(rng.choice([4, 6, 8, 10, 12, 16]))
    y, x = np.mgrid[0:size, 0:size] * cells // size
    return ((x + y) % 2).astype(float)


def draw_shapes(rng: np.random.Generator, canvas: np.ndarray, count: int, min_px: int, max_px: int,
                palette: np.ndarray) -> None:
    """Paint ``count`` random rectangles and discs (colours from ``palette``) in place, wrapping around.

    Shape: canvas ``(S, S, 3)``, palette ``(P, 3)``.
    """
    size = canvas.shape[0]
    for _ in range(count):
        h, w = rng.integers(min_px, max_px + 1, size=2)
        y0, x0 = rng.integers(0, size, size=2)
        rows, cols = (y0 + np.arange(h)) % size, (x0 + np.arange(w)) % size
        colour = palette[rng.integers(len(palette))] * rng.uniform(0.7, 1.15)
        alpha = rng.uniform(0.6, 1.0)
        region = canvas[np.ix_(rows, cols)]
        if rng.random() < 0.5:
            yy, xx = np.mgrid[0:h, 0:w]
            mask = ((yy - (h - 1) / 2) / (h / 2)) ** 2 + ((xx - (w - 1) / 2) / (w / 2)) ** 2 <= 1.0
        else:
            mask = np.ones((h, w), bool)
        region[mask] = (1 - alpha) * region[mask] + alpha * colour
        canvas[np.ix_(rows, cols)] = region


def _detail(rng: np.random.Generator, canvas: np.ndarray, strength: float) -> np.ndarray:
    """Fine luminance grain on top of a canvas."""
    grain = periodic_noise(rng, canvas.shape[0], 3.0, 24.0) - 0.5
    return np.clip(canvas * (1.0 + strength * grain[..., None]), 0.0, 1.0)


def _shape_count(size: int, per_kilotexel: float) -> int:
    return max(8, int(round(size * size / 1000.0 * per_kilotexel)))


def room_texture(rng: np.random.Generator, size: int, kind: str) -> np.ndarray:
    """A muted, periodic surface for a wall, floor or ceiling.

    Mixes a low-frequency colour field, one of stripes / checkers / noise octaves, and many small shapes.
    Shape: returns ``(size, size, 3)`` float in [0, 1].
    """
    hue = {"floor": rng.uniform(0.05, 0.12), "ceiling": rng.uniform(0.0, 1.0)}.get(kind, rng.uniform(0.0, 1.0))
    base = hsv(hue, rng.uniform(0.1, 0.3), rng.uniform(0.55, 0.8))
    second = hsv(hue + rng.uniform(-0.15, 0.15), rng.uniform(0.15, 0.45), rng.uniform(0.25, 0.5))
    low = periodic_noise(rng, size, size / 8, size)[..., None]
    canvas = base * (0.7 + 0.6 * low)
    layer = rng.choice(["stripes", "checkers", "octaves"])
    if layer == "stripes":
        mix = stripes(rng, size)
    elif layer == "checkers":
        mix = checkers(rng, size)
    else:
        mix = (periodic_noise(rng, size, 6.0, size / 2) > 0.5).astype(float)
    alpha = rng.uniform(0.35, 0.6)
    canvas = (1 - alpha * mix[..., None]) * canvas + alpha * mix[..., None] * second
    palette = np.stack([hsv(rng.uniform(), rng.uniform(0.1, 0.6), rng.uniform(0.1, 0.95)) for _ in range(6)])
    draw_shapes(rng, canvas, _shape_count(size, 1.6), max(3, size // 64), max(6, size // 8), palette)
    return _detail(rng, np.clip(canvas, 0.0, 1.0), 0.35)


def box_texture(rng: np.random.Generator, size: int, hue: float) -> np.ndarray:
    """A clutter box face: cardboard-like colour, tape stripes and label-like marks.

    Shape: returns ``(size, size, 3)`` float in [0, 1].
    """
    base = hsv(hue, rng.uniform(0.15, 0.35), rng.uniform(0.45, 0.75))
    canvas = base * (0.8 + 0.4 * periodic_noise(rng, size, size / 16, size)[..., None])
    tape = stripes(rng, size, max_waves=3, sharpness=12.0)[..., None]
    canvas = (1 - 0.5 * tape) * canvas + 0.5 * tape * hsv(hue + 0.5, 0.2, 0.9)
    palette = np.stack([hsv(hue + 0.5, 0.3, 0.95), hsv(hue, 0.5, 0.15), np.ones(3) * 0.95])
    draw_shapes(rng, canvas, _shape_count(size, 1.2), max(3, size // 64), max(6, size // 10), palette)
    return _detail(rng, np.clip(canvas, 0.0, 1.0), 0.3)


def item_texture(rng: np.random.Generator, size: int, hue: float, pattern: str) -> np.ndarray:
    """A face of an item: a saturated dominant ``hue`` in one of :data:`ITEM_PATTERNS`, with small marks.

    Shape: returns ``(size, size, 3)`` float in [0, 1].
    """
    main, dark = hsv(hue, 0.85, 0.9), hsv(hue, 0.9, 0.3)
    if pattern == "checkers":
        mix = checkers(rng, size)
    elif pattern == "stripes":
        mix = stripes(rng, size, max_waves=8, sharpness=8.0)
    elif pattern == "dots":
        cells = int(rng.choice([6, 8, 10]))
        y, x = (np.mgrid[0:size, 0:size] * cells / size) % 1.0
        mix = (np.hypot(x - 0.5, y - 0.5) < rng.uniform(0.22, 0.35)).astype(float)
    elif pattern == "camouflage":
        mix = (periodic_noise(rng, size, 8.0, size / 3) > 0.5).astype(float)
    else:
        raise ValueError(f"item_texture: pattern must be one of {ITEM_PATTERNS}, got {pattern!r}")
    # Both pattern colours share the hue, so the face reads as one dominant colour.
    canvas = (1 - mix[..., None]) * main + mix[..., None] * dark
    palette = np.stack([np.ones(3) * 0.97, hsv(hue, 0.6, 0.55), np.ones(3) * 0.05])
    draw_shapes(rng, canvas, _shape_count(size, 1.5), max(3, size // 64), max(5, size // 16), palette)
    return _detail(rng, np.clip(canvas, 0.0, 1.0), 0.25)


def to_uint8(texture: np.ndarray) -> np.ndarray:
    """Float [0, 1] -> uint8, rounded. Shape: unchanged."""
    return np.round(np.clip(texture, 0.0, 1.0) * 255.0).astype(np.uint8)
