"""``report.html`` of a key-shot run: summary, plots, a contact sheet of key-shots per segment, loop closures.

Choice: the page links its images as relative files inside the run folder (``keyshots/``, ``thumbnails/``,
the plot PNGs) instead of embedding them as base64: the images are outputs in their own right, the page
stays small, and the folder is self-contained (move or zip it whole). It has no script, no external
style sheet and no network reference. Every ``src``/``href`` it writes points at a file that exists.
"""
from __future__ import annotations

import html
from pathlib import Path
from urllib.parse import quote

from .result import KeyShotResult

REPORT_HTML = "report.html"

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table.summary td { padding: 0.1em 1em 0.1em 0; } table.summary td:first-child { color: #666; }
img.plot { width: 100%; border: 1px solid #eee; }
.sheet { display: grid; grid-template-columns: repeat(auto-fill, minmax(220px, 1fr)); gap: 0.8em; }
.card { border: 1px solid #ddd; border-radius: 4px; padding: 0.4em; font-size: 0.85em; }
.card img { width: 100%; display: block; }
.missing { color: #a00; font-style: italic; }
.cut { color: #a40; font-weight: bold; } .blank { background: #eee; }
.blankbox { background: #111; color: #ddd; text-align: center; padding: 2.5em 0; margin: 0 0 0.3em 0; }
table.closures td, table.closures th { padding: 0.3em 0.8em; text-align: left; vertical-align: top; }
table.closures img { width: 200px; display: block; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; font-size: 0.8em; }
"""


def href(relative: str | Path) -> str:
    """A relative path as an escaped, URL-quoted ``href``/``src`` value."""
    return html.escape(quote(Path(relative).as_posix()), quote=True)


def summary_table(summary: dict) -> str:
    """A two-column HTML table of ``summary`` (floats to 6 significant digits, lists joined by ' x ')."""
    rows = []
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, (list, tuple)):
            value = " x ".join(map(str, value))
        rows.append(f"<tr><td>{html.escape(str(key))}</td><td>{html.escape(str(value))}</td></tr>")
    return '<table class="summary">' + "".join(rows) + "</table>"


def _image(relative: str | None, alt: str, css: str = "") -> str:
    if not relative:
        return f'<p class="missing">{html.escape(alt)}: image not stored</p>'
    cls = f' class="{css}"' if css else ""
    return f'<img{cls} src="{href(relative)}" alt="{html.escape(alt, quote=True)}" loading="lazy">'


def _contact_sheet(result: KeyShotResult, keyshot_images: dict[int, str]) -> str:
    if not result.segments:
        return "<p>No segments.</p>"
    cards = []
    for i, segment in enumerate(result.segments):
        seconds = (segment.end - segment.start + 1) / result.fps if result.fps > 0 else 0.0
        caption = f"<b>segment {i}</b>: frames {segment.start}&ndash;{segment.end} ({seconds:.1f} s)"
        if segment.cut:
            caption += ' <span class="cut">after a cut</span>'
        if segment.kind == "blank":
            cards.append(f'<div class="card blank"><p class="blankbox">blank stretch</p>{caption}<br>'
                         "near-uniform frames (black, covered lens) and their fades: no key-shot</div>")
            continue
        caption += f"<br>key-shot: frame {segment.keyshot}"
        if result.sharpness is not None and 0 <= segment.keyshot < len(result.sharpness):
            caption += f", sharpness {float(result.sharpness[segment.keyshot]):.2f} x the video's median"
        cards.append(f'<div class="card">{_image(keyshot_images.get(i), f"key-shot of segment {i}")}'
                     f"{caption}</div>")
    return '<div class="sheet">' + "".join(cards) + "</div>"


def _closures_table(result: KeyShotResult, thumbnails: dict[int, str], stored_as: dict[int, int]) -> str:
    if not result.loop_closures:
        return "<p>No loop closures (no revisit detected).</p>"
    rows = ["<tr><th>frame</th><th>looks like frame</th><th>similarity</th></tr>"]
    for closure in result.loop_closures:
        cells = []
        for frame in (closure.frame, closure.matched_frame):
            shown = stored_as.get(frame, frame)
            note = "" if shown == frame else f" (nearest stored: {shown})"
            cells.append(f"<td>{frame}{html.escape(note)}{_image(thumbnails.get(frame), f'frame {frame}')}</td>")
        rows.append(f"<tr>{''.join(cells)}<td>{closure.similarity:.3f}</td></tr>")
    return '<table class="closures">' + "".join(rows) + "</table>"


def render_report(result: KeyShotResult, summary: dict, plots: dict[str, str], keyshot_images: dict[int, str],
                  thumbnails: dict[int, str] | None = None, stored_as: dict[int, int] | None = None,
                  parameters_text: str = "", timing_file: str | None = None) -> str:
    """The report page as text: the same for the same results (no wall-clock time in it).

    Args:
        summary: key -> value lines of the summary table.
        plots: plot name -> file (relative to the run folder), as :func:`report.plots.write_plots` returns.
        keyshot_images: segment index -> key-shot image (relative); a missing entry is shown as not stored.
        thumbnails: frame -> thumbnail image (relative) for the loop-closure table.
        stored_as: frame -> the frame whose thumbnail stands for it, where not the frame itself.
        parameters_text: the run's parameters (YAML or JSON), shown folded.
        timing_file: the run's timings (relative), linked below the summary when given.
    """
    title = f"Key-shots: {summary.get('input', '')}"
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(str(title))}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(str(title))}</h1>", summary_table(summary),
        *([f'<p>Wall-clock timings: <a href="{href(timing_file)}">{html.escape(str(timing_file))}</a> (kept out of '
           "the results, so identical runs give identical files).</p>"] if timing_file else []),
        "<h2>Consistency</h2>", _image(plots.get("consistency"), "consistency curve", "plot"),
        "<h2>Contact sheet: the key-shot of every segment</h2>", _contact_sheet(result, keyshot_images),
        "<h2>Key-frame x frame similarity</h2>", _image(plots.get("similarity_matrix"), "similarity matrix", "plot"),
        "<h2>Scene models and revisits</h2>", _image(plots.get("scene_similarity"), "scene similarity", "plot"),
        "<h3>Loop closures</h3>", _closures_table(result, thumbnails or {}, stored_as or {}),
    ]
    if parameters_text:
        parts.append(f"<h2>Parameters</h2><details><summary>show</summary><pre>{html.escape(parameters_text)}"
                     "</pre></details>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(out_dir: str | Path, result: KeyShotResult, summary: dict, plots: dict[str, str],
                 keyshot_images: dict[int, str], thumbnails: dict[int, str] | None = None,
                 stored_as: dict[int, int] | None = None, parameters_text: str = "",
                 timing_file: str | None = None) -> Path:
    """Write ``report.html`` into ``out_dir`` (arguments as for :func:`render_report`); returns its path."""
    path = Path(out_dir) / REPORT_HTML
    path.write_text(render_report(result, summary, plots, keyshot_images, thumbnails, stored_as, parameters_text,
                                  timing_file), encoding="utf-8")
    return path
