"""``keyshot frames INPUT --out DIR``: frames for reconstruction (the run folder is described in
:mod:`keyshot_torch.frames.run`)."""
from __future__ import annotations

from pathlib import Path

from ..config import load_config
from ..frames.config import FramesConfig
from ..frames.run import write_frames_run
from ..keyshot.video_run import prepare_out


def parse_camera(text: str | None) -> tuple[float, float, float, float] | None:
    """``"fx,fy,cx,cy"`` -> four numbers (checked by the run), None for None."""
    from ..errors import InputError

    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--camera: expected fx,fy,cx,cy (four numbers), got {text!r}") from None
    if len(values) != 4:
        raise InputError(f"--camera: expected fx,fy,cx,cy (four numbers), got {text!r}")
    return values


def frames_command(input: str | Path, out_dir: str | Path, *, budget: int | None = None, selector: str = "keyshot",
                   output_format: str = "images", sfm: bool = False, config_path: str | Path | None = None,
                   camera: str | None = None, overwrite: bool = False, progress: bool = True) -> dict:
    """The whole ``keyshot frames`` run; returns its summary. ``budget`` None is ``--auto``."""
    prepare_out(Path(out_dir), overwrite, (input, config_path))
    config = load_config(FramesConfig, config_path)
    return write_frames_run(input, out_dir, budget=budget, selector=selector, output_format=output_format, sfm=sfm,
                            config=config, camera=parse_camera(camera), overwrite=overwrite, progress=progress)
