import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import pytest

from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.config import (ALLOW_INF, apply_overrides, from_dict, load_config, load_yaml, parse_overrides,
                                  save_config, to_dict)
from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.odometry.config import OdometryConfig
from keyshot_torch.synth.config import SynthConfig
from training.config import TrainConfig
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


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 10 ** 400])
def test_non_finite_numbers_are_refused_with_the_field_named(value):
    with pytest.raises(InputError, match=r"config\.delta_s: expected a finite number"):
        from_dict(KeyShotConfig, {"delta_s": value})
    with pytest.raises(InputError, match=r"config\.appearance\.kernel_width: expected a finite number"):
        from_dict(KeyShotConfig, {"appearance": {"kernel_width": value}})
    with pytest.raises(InputError, match=r"config\.inner\.size\[1\]: expected a finite number"):
        from_dict(Outer, {"inner": {"size": [1.0, value]}})


@dataclass(frozen=True)
class Limits:
    most: Annotated[float, ALLOW_INF] = math.inf


def test_a_field_may_allow_infinity_but_never_nan():
    assert from_dict(Limits, {"most": -math.inf}).most == -math.inf
    with pytest.raises(InputError, match="most: expected a finite number, got nan"):
        from_dict(Limits, {"most": math.nan})


def test_integers_must_fit_in_64_bits():
    assert from_dict(Outer, {"count": 2 ** 63 - 1}).count == 2 ** 63 - 1
    with pytest.raises(InputError, match="count: expected an integer that fits in 64 bits, got 922337"):
        from_dict(Outer, {"count": 2 ** 63})
    with pytest.raises(InputError, match="count: expected an integer that fits in 64 bits, got an integer of"):
        from_dict(Outer, {"count": -10 ** 300})


@pytest.mark.parametrize("cls, data, where", [
    (SynthConfig, {"seed": -1}, "seed"), (KeyShotConfig, {"seed": -1}, "seed"),
    (OdometryConfig, {"seed": -5}, "seed"), (TrainConfig, {"seed": 2 ** 32}, "seed"),
    (TrainConfig, {"data": {"train": [{"seeds": [1, -1]}]}}, r"data\.train\[0\]\.seeds\[1\]"),
])
def test_seeds_are_checked_at_parse_time(cls, data, where):
    with pytest.raises(InputError, match=where + r": expected a seed \(integer\) in 0\.\.4294967295"):
        from_dict(cls, data)


def test_overrides_of_load_config_get_the_same_checks(tmp_path):
    assert load_config(SynthConfig, seed=7).seed == 7
    with pytest.raises(InputError, match=r"SynthConfig\.seed: expected a seed"):
        load_config(SynthConfig, seed=-1)
    (tmp_path / "s.yaml").write_text("frames: 5\n")
    with pytest.raises(InputError, match=r"s\.yaml\.frames: expected an integer"):
        load_config(SynthConfig, tmp_path / "s.yaml", frames="many")


def test_keys_that_are_not_strings_are_named():
    with pytest.raises(InputError, match=r"unknown key\(s\) 1, None, colour for Outer"):
        from_dict(Outer, {1: 2, None: 3, "colour": 4})


def test_yaml_reads_yaml_1_2_exponents_as_numbers(tmp_path):
    (tmp_path / "n.yaml").write_text("a: 1e-2\nb: 5E3\nc: -1.0e5\nd: '1e-2'\ne: 12\nf: .5e1\ng: 1.5\nh: e5\n")
    data = load_yaml(tmp_path / "n.yaml")
    assert data == {"a": 0.01, "b": 5000.0, "c": -100000.0, "d": "1e-2", "e": 12, "f": 5.0, "g": 1.5, "h": "e5"}
    assert type(data["e"]) is int
    (tmp_path / "k.yaml").write_text("delta_s: 25e-1\nappearance: {kernel_width: 5e-1}\n")
    config = load_config(KeyShotConfig, tmp_path / "k.yaml")
    assert (config.delta_s, config.appearance.kernel_width) == (2.5, 0.5)


@pytest.mark.parametrize("text, message", [
    ("a: 2020-13-45\n", "bad value"), (f"a: {'9' * 5000}\n", "bad value"),
    ("a: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
])
def test_yaml_values_the_constructors_refuse_are_format_errors(tmp_path, text, message):
    (tmp_path / "v.yaml").write_text(text)
    with pytest.raises(FormatError, match=r"v\.yaml.*" + message):
        load_yaml(tmp_path / "v.yaml")


def test_a_config_that_is_not_utf8_is_a_format_error(tmp_path):
    (tmp_path / "b.yaml").write_bytes(b"seed: \xff\xfe\n")
    with pytest.raises(FormatError, match="not a UTF-8 text file"):
        load_yaml(tmp_path / "b.yaml")


def test_set_overrides_are_yaml_values_on_dotted_keys():
    overrides = parse_overrides(["optim.lr=1e-2", "dagger.rounds=0", "data.cache_dir=out/x", "model.hidden_size="])
    assert overrides == {"optim.lr": 0.01, "dagger.rounds": 0, "data.cache_dir": "out/x", "model.hidden_size": None}
    data = apply_overrides({"optim": {"lr": 1.0}, "seed": 3}, overrides)
    assert data == {"optim": {"lr": 0.01}, "seed": 3, "dagger": {"rounds": 0}, "data": {"cache_dir": "out/x"},
                    "model": {"hidden_size": None}}
    for bad in ("rounds", "=3", "dagger..rounds=1", "a=[1, 2", "a=!!python/name:os.system"):
        with pytest.raises(InputError, match="--set"):
            parse_overrides([bad])
    with pytest.raises(InputError, match="override seed.x: seed is not a mapping"):
        apply_overrides({"seed": 3}, {"seed.x": 1})


@pytest.mark.parametrize("data, message", [
    ({"rig": {"width": 0}}, r"config\.rig: width: expected an image width >= 8 pixels, got 0"),
    ({"rig": {"fy": 0.0}}, "rig: fy: expected a focal length > 0"),
    ({"rig": {"baseline_m": -0.1}}, "rig: baseline_m"),
    ({"scene": {"room_size_m": [9.0, 0.1, 3.0]}}, "scene: room_size_m"),
    ({"scene": {"max_landmarks": 0}}, "scene: max_landmarks"),
    ({"render": {"motion_blur_samples": 0}}, "render: motion_blur_samples"),
    ({"handheld": {"orbit_radius_m": 0.0}}, "handheld: orbit_radius_m"),
    ({"euroc": {"start_s": -1.0}}, "euroc: start_s"),
    ({"imu": {"accelerometer_random_walk": -1e-3}}, "imu: accelerometer_random_walk"),
    ({"frames": 0}, "frames: expected a frame count >= 1"),
])
def test_synth_config_ranges_are_checked_when_read(data, message):
    with pytest.raises(InputError, match=message):
        from_dict(SynthConfig, data)
