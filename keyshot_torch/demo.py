"""``keyshot demo``: the project's main job on an embedded default, written as one ``index.html``.

It grows with the project; today it generates the default hand-held investigation and shows what was
generated: the summary, and one frame per labelled segment.
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import cv2
import numpy as np

from .config import load_config
from .sources.synthetic import SyntheticSequence
from .synth.config import SynthConfig
from .synth.generate import generate_world

THUMB_WIDTH = 256


def _segment_sheet(sequence: SyntheticSequence, path: Path) -> list[dict]:
    """One middle frame of every labelled segment, side by side, written as a PNG contact sheet."""
    segments = sequence.labels["segments"]
    thumbs = []
    for seg in segments:
        middle = (seg["start"] + seg["end"]) // 2
        image = sequence.euroc.image("cam0", middle, gray=False)
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        h = int(round(image.shape[0] * THUMB_WIDTH / image.shape[1]))
        thumbs.append(cv2.resize(image, (THUMB_WIDTH, h), interpolation=cv2.INTER_AREA))
    sheet = np.concatenate(thumbs, axis=1)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return segments


def run_demo(out: Path, progress: bool = True) -> Path:
    """Run the demo into ``out`` and return the path of its ``index.html``."""
    out.mkdir(parents=True, exist_ok=True)
    world_dir = out / "handheld"
    summary = generate_world(load_config(SynthConfig), world_dir, overwrite=True, progress=progress)
    sequence = SyntheticSequence(world_dir)
    segments = _segment_sheet(sequence, out / "segments.png")
    rows = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>"
                   for k, v in summary.items())
    seg_rows = "".join(f"<tr><td>{s['start']}</td><td>{s['end']}</td><td>{s['kind']}</td><td>{s['item']}</td></tr>"
                       for s in segments)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>keyshot_torch demo</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 8px}}</style>
</head><body><h1>keyshot_torch demo</h1>
<h2>Synthetic hand-held investigation</h2><p>EuRoC ASL folder: <code>handheld/mav0</code>,
labels: <a href="handheld/labels.json">labels.json</a></p>
<table>{rows}</table>
<h3>One frame per labelled segment</h3><img src="segments.png" alt="segments">
<table><tr><th>start</th><th>end</th><th>kind</th><th>item</th></tr>{seg_rows}</table>
<p>Revisits: <code>{html.escape(json.dumps(sequence.labels['revisits']))}</code></p>
</body></html>"""
    index = out / "index.html"
    tmp = index.with_suffix(".html.tmp")
    tmp.write_text(page)
    tmp.replace(index)
    return index
