"""``report.html`` of ``keyshot frames``: the summary, the kept frames as a contact sheet and, after SfM, the
registered camera path (``camera_path.png``). Images are linked as relative files, as in the key-shot report."""
from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..figure import new_figure, save_png
from ..keyshot.report import href, summary_table

REPORT_HTML = "report.html"
CAMERA_PATH_PNG = "camera_path.png"

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table.summary td { padding: 0.1em 1em 0.1em 0; } table.summary td:first-child { color: #666; }
img.plot { width: 100%; border: 1px solid #eee; }
.sheet { display: grid; grid-template-columns: repeat(auto-fill, minmax(220px, 1fr)); gap: 0.8em; }
.card { border: 1px solid #ddd; border-radius: 4px; padding: 0.4em; font-size: 0.85em; }
.card img { width: 100%; display: block; } .missing { color: #a00; }
"""


def plot_camera_path(path: Path, T_world_cam: dict[str, np.ndarray], names: list[str]) -> Path | None:
    """Top and side views of the registered camera centres in name (time) order, the viewing directions as short
    ticks; None when fewer than 2 images are registered."""
    registered = [n for n in names if n in T_world_cam]
    if len(registered) < 2:
        return None
    poses = np.stack([T_world_cam[n] for n in registered])
    centres = poses[:, :3, 3] - poses[:, :3, 3].mean(axis=0)
    # principal axes of the path: the two largest spans drawn first (COLMAP's world has no up direction)
    _, _, axes = np.linalg.svd(centres, full_matrices=False)
    local = centres @ axes.T
    forward = poses[:, :3, 2] @ axes.T
    span = float(np.ptp(local, axis=0).max()) or 1.0
    figure = new_figure(10, 4.5)
    for k, (i, j, title) in enumerate(((0, 1, "main plane"), (0, 2, "side"))):
        ax = figure.add_subplot(1, 2, k + 1)
        ax.plot(local[:, i], local[:, j], "-", color="#999", lw=0.8)
        ax.scatter(local[:, i], local[:, j], c=np.arange(len(local)), cmap="viridis", s=14, zorder=3)
        tick = 0.04 * span
        for p, f in zip(local, forward):
            ax.plot([p[i], p[i] + tick * f[i]], [p[j], p[j] + tick * f[j]], color="#c33", lw=0.7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"registered cameras ({len(registered)}), {title}; colour = time")
    return save_png(figure, path)


def write_report(out_dir: Path, summary: dict, rows: list[dict], camera_path: str | None) -> Path:
    """``report.html``: ``rows`` are the kept frames (``file``, ``frame``, ``reason``, ``sharpness``,
    ``overlap``, ``registered``)."""
    cards = []
    for row in rows:
        state = "" if row.get("registered") is None else (
            " &middot; registered" if row["registered"] else " &middot; <span class=missing>not registered</span>")
        overlap = "" if not np.isfinite(row["overlap"]) else f" &middot; overlap {row['overlap']:.2f}"
        cards.append(f'<div class=card><img src="{href(row["file"])}" loading=lazy alt="frame {row["frame"]}">'
                     f'frame {row["frame"]} &middot; {html.escape(row["reason"])} &middot; sharpness '
                     f'{row["sharpness"]:.2f}{overlap}{state}</div>')
    path_html = (f'<h2>Registered camera path</h2><img class=plot src="{href(camera_path)}" alt="camera path">'
                 if camera_path else "")
    page = (f"<!doctype html><html><head><meta charset=utf-8><title>keyshot frames</title><style>{_STYLE}"
            f"</style></head><body><h1>Frames for reconstruction</h1>{summary_table(summary)}{path_html}"
            f"<h2>Kept frames ({len(rows)})</h2><div class=sheet>{''.join(cards)}</div></body></html>\n")
    out = out_dir / REPORT_HTML
    out.write_text(page, encoding="utf-8")
    return out
