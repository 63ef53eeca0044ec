"""``keyshot video INPUT --out DIR``: the key-shot method over a video file, an image folder or a EuRoC folder
(cam0); the run folder is described in :mod:`keyshot_torch.keyshot.video_run`."""
from __future__ import annotations

from pathlib import Path

from ..config import load_config
from ..keyshot.config import KeyShotConfig
from ..keyshot.video_run import keyshot_pipeline_for, prepare_out, write_video_run
from ..sources.open import open_sequence


def video_command(input: str | Path, out_dir: str | Path, config_path: str | Path | None = None,
                  progress: bool = True, overwrite: bool = False) -> dict:
    """The whole ``keyshot video`` run; returns its one-screen summary (plain values).

    Args:
        input: a video file, an image folder or a EuRoC folder (its cam0 is used).
        out_dir: the run folder; it must not exist or be empty, unless ``overwrite`` (then it is replaced).
        config_path: YAML of :class:`KeyShotConfig` (default: the method's published values).
    """
    out_dir = Path(out_dir)
    prepare_out(out_dir, overwrite, (input, config_path))
    source = open_sequence(input)
    config = load_config(KeyShotConfig, config_path)
    pipeline, prepare = keyshot_pipeline_for(source, config)
    return write_video_run(source, pipeline, out_dir, input_path=input, config=config, progress=progress,
                           overwrite=overwrite, prepare=prepare)
