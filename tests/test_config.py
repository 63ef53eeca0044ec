from dataclasses import dataclass, field
from typing import Literal

import pytest

from keyshot_torch.config import from_dict, load_config, save_config, to_dict
from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.synth.config import SynthConfig
from conftest import PROJECT_ROOT


@dataclass(frozen=True)
class Inner:
    size: tuple[float, float] = (1.0, 2.0)
    mode: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    count: int = 3
    name: str | None = None
    inner: Inner = field(default_factory=Inner)
    steps: tuple[str, ...] = ()


def test_nested_values_and_coercion():
    cfg = from_dict(Outer, {"count": 5, "inner": {"size": [3, 4], "mode": "b"}, "steps": ["x", "y"]})
    assert cfg == Outer(count=5, inner=Inner(size=(3.0, 4.0), mode="b"), steps=("x", "y"))
    assert isinstance(cfg.inner.size[0], float)


def test_unknown_key_is_named():
    with pytest.raises(InputError, match=r"unknown key\(s\) colour .*Inner"):
        from_dict(Outer, {"inner": {"colour": 1}})


@pytest.mark.parametrize("data, pattern", [
    ({"count": "three"}, "count: expected an integer"),
    ({"count": True}, "count: expected an integer"),
    ({"inner": {"mode": "c"}}, "mode: expected one of"),
    ({"inner": {"size": [1.0]}}, "size: expected 2 values"),
    ({"inner": 5}, "expected a mapping"),
])
def test_bad_values_are_named(data, pattern):
    with pytest.raises(InputError, match=pattern):
        from_dict(Outer, data)


def test_yaml_round_trip(tmp_path):
    cfg = Outer(count=7, name="n", inner=Inner((0.5, 0.25), "b"), steps=("orbit:0:5",))
    save_config(cfg, tmp_path / "c.yaml")
    assert load_config(Outer, tmp_path / "c.yaml") == cfg
    assert to_dict(cfg)["inner"]["size"] == [0.5, 0.25]


def test_yaml_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("count: 3\ninner: [unclosed\n")
    with pytest.raises(FormatError, match=r"bad\.yaml:\d+: invalid YAML"):
        load_config(Outer, bad)
    with pytest.raises(InputError, match="config file not found"):
        load_config(Outer, tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(FormatError, match="mapping at the top level"):
        load_config(Outer, tmp_path / "list.yaml")


def test_shipped_handheld_config_states_the_defaults():
    assert load_config(SynthConfig, PROJECT_ROOT / "configs/synth/handheld.yaml") == SynthConfig()


@pytest.mark.parametrize("name", ["euroc_mh01.yaml", "euroc_v101.yaml"])
def test_shipped_euroc_configs_load(name):
    cfg = load_config(SynthConfig, PROJECT_ROOT / "configs/synth" / name)
    assert cfg.trajectory == "euroc" and cfg.rig.stereo and cfg.rig.fps == 20.0
    assert (cfg.rig.width, cfg.rig.height, cfg.rig.fx) == (752, 480, 458.654)
