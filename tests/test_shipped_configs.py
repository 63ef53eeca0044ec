"""Every YAML file in configs/ loads through its dataclasses (so a key that no longer exists fails), and holds only
what differs from their defaults, which live in the dataclasses alone.

``configs/synth/handheld.yaml`` is the exception on purpose: it documents the synthetic defaults, and
``test_config.test_shipped_handheld_config_states_the_defaults`` keeps it equal to ``SynthConfig()``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from keyshot_torch.config import from_dict, load_config, load_yaml, project_path, to_dict
from keyshot_torch.errors import InputError
from keyshot_torch.evaluation.ablation_config import AblationFile, deep_merge, read_ablation_file
from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.odometry.config import OdometryConfig
from keyshot_torch.selectors import SELECTORS, sensor_params
from keyshot_torch.synth.config import SynthConfig
from training.config import TrainConfig

from conftest import PROJECT_ROOT

CONFIGS = sorted((PROJECT_ROOT / "configs").rglob("*.yaml"))
DOCUMENTS_THE_DEFAULTS = PROJECT_ROOT / "configs" / "synth" / "handheld.yaml"
KEPT = {(f"configs/synth/{name}.yaml", "euroc.groundtruth"): "the file is named after the trajectory it flies"
        for name in ("euroc_mh01", "mh01_easy", "mh01_euroc")}


def _ablation_parts(path: Path) -> tuple[AblationFile, list[tuple[str, type, dict]]]:
    """The file as :class:`AblationFile` and every mapping inside it that another dataclass reads:
    ``(where, class, mapping)``."""
    where = path.name
    grid = read_ablation_file(load_yaml(path), where)
    parts = []
    for i, entry in enumerate(grid.sequences):
        base = project_path(entry.path, path)
        if base is not None and base.is_file():
            parts.append((f"{where}: sequences[{i}]", SynthConfig, deep_merge(load_yaml(base), entry.synth)))
    for i, variant in enumerate(grid.selectors):
        parts.append((f"{where}: selectors[{i}]", SELECTORS[variant.selector or variant.name][1], variant.params))
    parts += [(f"{where}: variants[{i}]", KeyShotConfig, v.params) for i, v in enumerate(grid.variants)]
    if grid.kind == "slam":
        parts += [(f"{where}: odometry", OdometryConfig, {**grid.odometry, "mode": mode}) for mode in grid.modes]
    return grid, parts


def load_shipped(path: Path) -> None:
    """Read ``path`` with the dataclasses of its folder; raises :class:`InputError` for an unknown key."""
    folder = path.parent.name
    if folder == "synth":
        load_config(SynthConfig, path)
    elif folder == "train":
        load_config(TrainConfig, path)
    elif folder == "ablation":
        for where, cls, data in _ablation_parts(path)[1]:
            from_dict(cls, data, where=where)
    else:
        raise AssertionError(f"{path}: no loader for configs/{folder}/ (add one here)")


def restated(data: dict, defaults, prefix: str = "") -> list[str]:
    """Dotted keys of ``data`` whose value is the default of dataclass instance ``defaults`` at that key (nested
    mappings are walked; an empty mapping states nothing, so it is listed too)."""
    found = []
    for key, value in data.items():
        default = getattr(defaults, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(default):
            found += restated(value, default, f"{prefix}{key}.") if value else [f"{prefix}{key}"]
        elif value == to_dict(default):
            found.append(f"{prefix}{key}")
    return found


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.relative_to(PROJECT_ROOT)))
def test_every_shipped_config_loads_through_its_dataclass(path):
    load_shipped(path)


def test_a_key_that_no_longer_exists_fails(tmp_path):
    for folder, text in (("synth", "rig: {widht: 3}\n"), ("train", "optim: {learning_rate: 0.1}\n"),
                         ("ablation", "kind: slam\nsequences: [x]\nselectors: [{name: interval, "
                                      "params: {every: 3}}]\n")):
        path = tmp_path / folder / "bad.yaml"
        path.parent.mkdir()
        path.write_text(text)
        with pytest.raises(InputError, match="unknown key"):
            load_shipped(path)


@pytest.mark.parametrize("path", [p for p in CONFIGS if p != DOCUMENTS_THE_DEFAULTS],
                         ids=lambda p: str(p.relative_to(PROJECT_ROOT)))
def test_shipped_configs_state_only_what_differs_from_the_defaults(path):
    name = str(path.relative_to(PROJECT_ROOT))
    data = load_yaml(path)
    if path.parent.name == "synth":
        found = restated(data, SynthConfig())
    elif path.parent.name == "train":
        found = restated(data, TrainConfig())
    else:
        grid, parts = _ablation_parts(path)
        defaults = {f.name: f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
                    for f in dataclasses.fields(AblationFile)
                    if (f.default, f.default_factory) != (dataclasses.MISSING, dataclasses.MISSING)}
        written = {key: data[key] for key in data if data[key] is not None}
        found = [key for key, value in written.items() if key in defaults and value == to_dict(defaults[key])]
        for where, cls, params in parts:
            if cls is SynthConfig or cls is OdometryConfig:
                continue  # overrides of another file, and the cell's mode
            selector = next((n for n, (_, c) in SELECTORS.items() if c is cls), None)
            by_sensor = set(sensor_params(selector, {}, stereo=True, imu=False)) if selector else set()
            found += [f"{where}.{key}" for key in restated(params, cls()) if key.split(".")[0] not in by_sensor]
    assert [key for key in found if (name, key) not in KEPT] == []
