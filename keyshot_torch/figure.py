"""Matplotlib figures on the Agg canvas, created lazily.

matplotlib writes its font cache under HOME the first time it is imported, so library modules import it only
here, inside the functions, when a picture is actually drawn (no side effects at import, no pyplot state).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .files import write_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def new_figure(width_in: float, height_in: float, dpi: int = 100) -> "Figure":
    """A constrained-layout figure attached to an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def save_png(figure: "Figure", path: str | Path) -> Path:
    """Write ``figure`` as PNG under a temporary name, then rename it to ``path``."""
    return write_atomic(path, lambda tmp: figure.savefig(tmp, format="png"))
