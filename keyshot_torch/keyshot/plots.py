"""Pictures of a key-shot run (matplotlib's object API with the Agg canvas; no pyplot state).

* ``consistency.png``: the consistency curve (and the mean frame-to-frame similarity) over frames, segment
  boundaries as vertical lines, key-frames as triangles, key-shots as stars.
* ``similarity_matrix.png``: the ``(K, N)`` key-frame x frame appearance similarity as a heat map.
* ``scene_similarity.png``: the scene-model similarity of every frame to each key model (``(M, N)``
  drawn, grey where the key model does not exist yet), loop closures as circles at (frame, matched model).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .result import KeyShotResult
from ..figure import new_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PLOT_FILES = {"consistency": "consistency.png", "similarity_matrix": "similarity_matrix.png",
              "scene_similarity": "scene_similarity.png"}
_DPI = 100


def _figure(height_in: float = 3.6) -> "Figure":
    return new_figure(11, height_in, _DPI)


def _save(fig: "Figure", path: str | Path) -> Path:
    path = Path(path)
    fig.canvas.print_png(str(path))
    return path


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_consistency(result: KeyShotResult, path: str | Path, true_boundaries=None) -> Path:
    """Write the consistency curve with boundaries, key-frames and key-shots; optional labelled boundaries
    (``true_boundaries``, frame indices) are drawn as dotted green lines."""
    fig = _figure()
    ax = fig.add_subplot()
    frames = np.arange(result.frames)
    consistency = np.asarray(result.consistency, dtype=float)
    ax.plot(frames, np.asarray(result.mean_similarity, dtype=float), color="0.7", lw=0.8,
            label="frame-to-frame similarity")
    ax.plot(frames, consistency, color="tab:blue", lw=1.4, label="consistency")
    for i, segment in enumerate(result.segments[1:]):
        ax.axvline(segment.start - 0.5, color="tab:red", lw=2.0 if segment.cut else 0.9, alpha=0.7,
                   ls="--" if segment.cut else "-", label="segment boundary" if i == 0 else None)
    for i, (start, end) in enumerate(result.blank_stretches):
        ax.axvspan(start - 0.5, end + 0.5, color="0.2", alpha=0.25, lw=0, label="blank stretch" if i == 0 else None)
    for i, frame in enumerate(true_boundaries or ()):
        ax.axvline(frame - 0.5, color="tab:green", lw=1.0, ls=":", label="labelled boundary" if i == 0 else None)
    keyframes = np.asarray([k for k in result.keyframes if 0 <= k < result.frames], dtype=int)
    if keyframes.size:
        ax.plot(keyframes, consistency[keyframes], "v", color="tab:orange", ms=6, label="key-frame")
    keyshots = np.asarray([k for k in result.keyshots if 0 <= k < result.frames], dtype=int)
    if keyshots.size:
        ax.plot(keyshots, consistency[keyshots], "*", color="tab:purple", ms=12, label="key-shot")
    ax.set_xlim(-0.5, max(result.frames - 0.5, 0.5))
    ax.set_xlabel("frame")
    ax.set_ylabel("similarity")
    ax.set_title(f"Consistency: {len(result.segments)} segments, {len(result.keyframes)} key-frames")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _save(fig, path)


def plot_similarity_matrix(result: KeyShotResult, path: str | Path) -> Path:
    """Write the ``(K, N)`` key-frame x frame similarity matrix as a heat map."""
    matrix = np.asarray(result.similarity_matrix, dtype=float)
    fig = _figure(max(2.5, min(8.0, 1.5 + 0.18 * matrix.shape[0])))
    ax = fig.add_subplot()
    if matrix.size == 0:
        _empty(ax, "no key-frames")
    else:
        image = ax.imshow(np.ma.masked_invalid(matrix), aspect="auto", interpolation="nearest", cmap="viridis",
                          extent=(-0.5, matrix.shape[1] - 0.5, matrix.shape[0] - 0.5, -0.5))
        fig.colorbar(image, ax=ax, label="similarity", pad=0.01)
        keyframes = list(result.keyframes)
        if len(keyframes) == len(matrix) and len(matrix) <= 40:
            ax.set_yticks(range(len(matrix)), [str(k) for k in keyframes], fontsize=7)
        ax.set_ylabel("key-frame")
        ax.set_xlabel("frame")
    ax.set_title("Key-frame x frame appearance similarity")
    return _save(fig, path)


def _model_of_frame(key_model_frames: np.ndarray, frame: int) -> int | None:
    """Index of the last key model stored at or before ``frame``."""
    if key_model_frames.size == 0:
        return None
    index = int(np.searchsorted(key_model_frames, frame, side="right")) - 1
    return max(index, 0)


def plot_scene_similarity(result: KeyShotResult, path: str | Path) -> Path:
    """Write the scene-model similarity (key models x frames) with the loop closures marked."""
    matrix = np.asarray(result.scene_similarity, dtype=float)
    model_frames = np.asarray(result.key_model_frames, dtype=np.int64)
    models = matrix.shape[1] if matrix.ndim == 2 else 0
    fig = _figure(max(2.5, min(8.0, 1.5 + 0.18 * models)))
    ax = fig.add_subplot()
    if matrix.ndim != 2 or matrix.size == 0:
        _empty(ax, "no key models")
    else:
        from matplotlib import colormaps

        cmap = colormaps["magma"].with_extremes(bad="0.85")
        image = ax.imshow(np.ma.masked_invalid(matrix.T), aspect="auto", interpolation="nearest", cmap=cmap,
                          extent=(-0.5, matrix.shape[0] - 0.5, matrix.shape[1] - 0.5, -0.5))
        fig.colorbar(image, ax=ax, label="scene similarity", pad=0.01)
        if len(model_frames) == matrix.shape[1] and matrix.shape[1] <= 40:
            ax.set_yticks(range(matrix.shape[1]), [f"{f}" for f in model_frames], fontsize=7)
        points = [(c.frame, _model_of_frame(model_frames, c.matched_frame)) for c in result.loop_closures]
        points = [(x, y) for x, y in points if y is not None]
        if points:
            xs, ys = zip(*points)
            ax.plot(xs, ys, "o", mfc="none", mec="tab:cyan", mew=1.5, ms=8, label="loop closure")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_ylabel("key model (stored at frame)")
        ax.set_xlabel("frame")
    ax.set_title(f"Scene-model similarity: {len(model_frames)} key models, "
                 f"{len(result.loop_closures)} loop closure{'' if len(result.loop_closures) == 1 else 's'}")
    return _save(fig, path)


def write_plots(result: KeyShotResult, out_dir: str | Path, true_boundaries=None) -> dict[str, str]:
    """Write the three plots into ``out_dir``; returns name -> file name (relative to ``out_dir``)."""
    out_dir = Path(out_dir)
    plot_consistency(result, out_dir / PLOT_FILES["consistency"], true_boundaries)
    plot_similarity_matrix(result, out_dir / PLOT_FILES["similarity_matrix"])
    plot_scene_similarity(result, out_dir / PLOT_FILES["scene_similarity"])
    return dict(PLOT_FILES)
