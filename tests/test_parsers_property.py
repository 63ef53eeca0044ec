"""Property-based tests of every reader of user input: whatever the input, the result is a parsed value or a
typed :class:`KeyshotError`, never another exception (hypothesis; each test is kept to well under a second or two
per hundred examples).

Covered: EuRoC cam ``data.csv``, imu ``data.csv``, ground-truth csv, ``sensor.yaml`` (camera and IMU),
``labels.json``, YAML text, :func:`from_dict` over every dataclass config, ``--set`` overrides of the training
config, ``landmarks.csv``.
"""
from __future__ import annotations

import dataclasses
import json
import tempfile
import typing
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from keyshot_torch.appearance.config import AppearanceConfig
from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.config import YamlError, from_dict, parse_overrides, parse_yaml
from keyshot_torch.errors import KeyshotError
from keyshot_torch.odometry.config import OdometryConfig
from keyshot_torch.reconstruction.config import ReconstructionConfig
from keyshot_torch.selectors import SELECTORS
from keyshot_torch.selectors.geometric import ImuTriggerConfig
from keyshot_torch.sources.euroc import (read_camera_yaml, read_groundtruth_csv, read_image_index, read_imu_csv,
                                         read_imu_yaml)
from keyshot_torch.sources.labels import read_labels
from keyshot_torch.synth.config import SynthConfig
from keyshot_torch.tracking.frontend import FrontEndConfig
from keyshot_torch.tracking.oracle import OracleConfig
from training.run import load_train_config
from training.config import TrainConfig

PROPERTY = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
WORK = Path(tempfile.mkdtemp(prefix="keyshot-property-"))

CONFIG_CLASSES = sorted({SynthConfig, KeyShotConfig, AppearanceConfig, OdometryConfig, ReconstructionConfig,
                         TrainConfig, FrontEndConfig, OracleConfig, ImuTriggerConfig,
                         *(config for _, config in SELECTORS.values())}, key=lambda c: c.__name__)


def parsed_or_typed_error(call, *args):
    """Run ``call``; a KeyshotError is an accepted outcome, any other exception fails the test."""
    try:
        return call(*args)
    except KeyshotError:
        return None


def write(name: str, content: str | bytes) -> Path:
    path = WORK / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8", "surrogatepass"))
    return path


# ----------------------------------------------------------------------------------------- text tables

ODD_TOKENS = ["", " ", "nan", "-nan", "inf", "-inf", "1e400", "-1e400", "0x10", "1_000", "\u0661\u0662", "\u00b2",
              "1.5e", "+", "--1", "1,5", "9" * 25, "-" + "9" * 25, "1e-2", "0", "-0", "1.0", "abc", "\x00", "#x"]
NUMBER = st.one_of(st.integers(-2 ** 70, 2 ** 70).map(str), st.floats().map(repr),
                   st.integers(0, 2 ** 62).map(str), st.sampled_from(ODD_TOKENS))
FIELD = st.one_of(NUMBER, st.text(max_size=6))


def table(widths: tuple[int, ...]):
    """CSV text: rows of about ``widths`` fields (numbers, odd tokens, text), comments and blank lines; times in
    the first column often increasing so that the later checks are reached."""
    @st.composite
    def build(draw):
        lines = []
        t = draw(st.integers(0, 2 ** 62))
        for _ in range(draw(st.integers(0, 12))):
            kind = draw(st.integers(0, 9))
            if kind == 0:
                lines.append(draw(st.sampled_from(["", "#timestamp [ns],x", "   ", "# comment"])))
                continue
            width = draw(st.sampled_from(widths)) + (draw(st.integers(-1, 1)) if kind == 1 else 0)
            fields = [draw(FIELD) if kind == 2 else draw(st.floats(-1e3, 1e3).map(repr)) for _ in range(width)]
            if fields and kind != 2:
                t += draw(st.integers(-1, 10 ** 8))
                fields[0] = str(t)
            lines.append(",".join(fields))
        text = "\n".join(lines)
        return draw(st.one_of(st.just(text), st.just(text.encode()), st.binary(max_size=40)))
    return build()


@PROPERTY
@given(table((2,)))
def test_camera_data_csv(content):
    parsed_or_typed_error(read_image_index, write("cam0/data.csv", content))


@PROPERTY
@given(table((7,)))
def test_imu_data_csv(content):
    parsed_or_typed_error(read_imu_csv, write("imu0/data.csv", content))


@PROPERTY
@given(table((8, 17)))
def test_groundtruth_csv(content):
    parsed_or_typed_error(read_groundtruth_csv, write("gt/data.csv", content))
    parsed_or_typed_error(read_groundtruth_csv, write("gt/data.csv", content), "keep_first")


@PROPERTY
@given(table((8,)))
def test_landmarks_csv(content):
    from keyshot_torch.synth.world import SyntheticSequence

    world = object.__new__(SyntheticSequence)  # only the landmark reader, without a whole world around it
    world.root = WORK / "world"
    write("world/landmarks.csv", content)
    parsed_or_typed_error(lambda: world.landmarks)


# ----------------------------------------------------------------------------------------- YAML and JSON values

SCALAR = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.floats(), st.text(max_size=8),
                   st.sampled_from(["1e-2", "2.5", "stereo", "handheld", "euroc", "similarity", "local-ba", "onnx",
                                    "-1", ".inf", "pinhole", "radial-tangential"]))
VALUE = st.recursive(SCALAR, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                     st.dictionaries(st.text(max_size=5), inner, max_size=4)),
                     max_leaves=12)
YAML_TEXT = st.one_of(st.text(max_size=60), st.sampled_from(["a: [", "a: 2020-13-45", "a: !!python/name:os.system",
                                                            "? [a]\n: 1", "a: &x [*x]", "%YAML:1.0\na: 1",
                                                            "a: 0x1g", "a: 1e-2", "- 1\n- 2", "a: " + "9" * 5000]))


@PROPERTY
@given(YAML_TEXT)
def test_yaml_text_is_a_value_or_a_yaml_error(text):
    try:
        parse_yaml(text)
    except YamlError:
        pass


def sensor_mapping(keys: list[str]):
    def matrix():
        return st.one_of(VALUE, st.fixed_dictionaries({"rows": st.sampled_from([4, 3, "4"]), "cols": st.just(4),
                                                       "data": st.lists(st.one_of(st.floats(), SCALAR), min_size=15,
                                                                        max_size=17)}))
    numbers = st.lists(st.one_of(st.floats(-1e3, 1e3), SCALAR), min_size=3, max_size=5)
    values = {"T_BS": matrix(), "resolution": st.one_of(st.lists(st.integers(-5, 2 ** 40), max_size=3), VALUE),
              "intrinsics": numbers, "distortion_coefficients": numbers}
    return st.fixed_dictionaries({}, optional={k: st.one_of(values.get(k, st.floats()), VALUE) for k in keys})


CAMERA_KEYS = ["camera_model", "distortion_model", "resolution", "intrinsics", "distortion_coefficients", "T_BS",
               "rate_hz"]
IMU_KEYS = ["T_BS", "rate_hz", "gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
            "accelerometer_random_walk"]


@PROPERTY
@given(st.one_of(sensor_mapping(CAMERA_KEYS).map(lambda d: "%YAML:1.0\n" + yaml.safe_dump(d)), YAML_TEXT,
                 st.binary(max_size=30)))
def test_camera_sensor_yaml(content):
    parsed_or_typed_error(read_camera_yaml, write("cam0/sensor.yaml", content))


@PROPERTY
@given(st.one_of(sensor_mapping(IMU_KEYS).map(yaml.safe_dump), YAML_TEXT))
def test_imu_sensor_yaml(content):
    parsed_or_typed_error(read_imu_yaml, write("imu0/sensor.yaml", content))


@st.composite
def labels(draw):
    """labels.json objects: mostly well-formed segments and revisits with random damage, or any JSON value."""
    frames = draw(st.one_of(st.integers(1, 30), VALUE))
    segments, start = [], 0
    for _ in range(draw(st.integers(0, 4))):
        end = start + draw(st.integers(-1, 10))
        segment = {"start": start, "end": end, "kind": draw(st.sampled_from(["orbit", "transit", 3])),
                   "item": draw(st.one_of(st.none(), st.integers(0, 3), VALUE))}
        if draw(st.integers(0, 5)) == 0:
            segment[draw(st.sampled_from(["start", "end", "kind", "item"]))] = draw(VALUE)
        segments.append(segment)
        start = end + 1
    data = {"frames": frames if draw(st.booleans()) else start, "segments": segments,
            "fps": draw(st.one_of(st.just(10.0), VALUE)),
            "revisits": draw(st.lists(st.fixed_dictionaries({"start": st.one_of(st.integers(-2, 30), VALUE),
                                                              "end": st.integers(-2, 30), "item": VALUE}), max_size=2)),
            "item_in_view": draw(st.one_of(st.lists(st.one_of(st.none(), st.integers(0, 2)), max_size=30), VALUE))}
    for key in draw(st.lists(st.sampled_from(sorted(data)), max_size=2)):
        data.pop(key, None)
    return draw(st.sampled_from([data, draw(VALUE)]))


@PROPERTY
@given(st.one_of(labels().map(json.dumps), st.text(max_size=40), st.binary(max_size=20),
                 st.sampled_from(['{"frames": ' + "9" * 5000 + "}", "[" * 5000 + "]" * 5000, "NaN", '{"a": -Infinity}'])))
def test_labels_json(content):
    parsed_or_typed_error(read_labels, write("labels.json", content))


# ----------------------------------------------------------------------------------------- dataclass configs

def field_values(tp, depth: int):
    """Values for a field of type ``tp``: of its type most of the time (a mapping for a nested config), anything
    else otherwise."""
    hints_origin, args = typing.get_origin(tp), typing.get_args(tp)
    if hints_origin is typing.Annotated:
        return field_values(args[0], depth)
    if dataclasses.is_dataclass(tp):
        return st.one_of(config_mapping(tp, depth + 1), VALUE) if depth < 3 else VALUE
    if hints_origin in (typing.Union, __import__("types").UnionType):
        return st.one_of(*(field_values(a, depth) for a in args if a is not type(None)), st.none(), VALUE)
    if hints_origin is tuple:
        inner = field_values(args[0], depth) if args else VALUE
        return st.one_of(st.lists(inner, max_size=4), VALUE)
    if hints_origin is typing.Literal:
        return st.one_of(st.sampled_from(args), VALUE)
    if tp is float:
        return st.one_of(st.floats(), st.integers(-2 ** 1100, 2 ** 1100), VALUE)
    if tp is int:
        return st.one_of(st.integers(-3, 100), st.integers(-2 ** 70, 2 ** 70), VALUE)
    return VALUE


def config_mapping(cls, depth: int = 0):
    hints = typing.get_type_hints(cls, include_extras=True)
    known = {f.name: field_values(hints[f.name], depth) for f in dataclasses.fields(cls)}
    mapping = st.fixed_dictionaries({}, optional=known)
    return st.one_of(mapping, mapping, st.dictionaries(st.one_of(st.text(max_size=5), st.integers(), st.none()),
                                                       VALUE, max_size=3))


@PROPERTY
@given(st.sampled_from(CONFIG_CLASSES).flatmap(lambda cls: st.tuples(st.just(cls), config_mapping(cls))))
def test_from_dict_over_every_config_class(case):
    cls, data = case
    config = parsed_or_typed_error(from_dict, cls, data)
    assert config is None or isinstance(config, cls)


TRAIN_KEYS = ["seed", "threads", "trainer.max_epochs", "trainer.devices", "optim.lr", "optim.pos_weight",
              "dagger.threshold", "dagger.rounds", "data.train", "data.batch_size", "evaluation.tolerance",
              "teacher.zone_width_deg", "model.hidden_size", "data.train.seeds", "seed.x", "trainer"]
SET_VALUES = ["1e-2", "-1", "0", ".inf", ".nan", "null", "[1, 2]", "[{seeds: [1, -1]}]", "{max_epochs: 3}", "[",
              "!!python/name:os.system", "yes", "2020-13-45", "9" * 30, "'x'", ""]


@PROPERTY
@given(st.lists(st.tuples(st.one_of(st.sampled_from(TRAIN_KEYS), st.text(max_size=8)),
                          st.one_of(st.sampled_from(SET_VALUES), st.text(max_size=8))).map("=".join), max_size=4))
def test_set_overrides_of_the_training_config(items):
    overrides = parsed_or_typed_error(parse_overrides, items)
    if overrides is not None:
        config = parsed_or_typed_error(load_train_config, None, overrides)
        assert config is None or isinstance(config, TrainConfig)
