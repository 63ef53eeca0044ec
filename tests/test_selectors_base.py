"""The selector interface, AnyOf, run_selector and the registry."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.selectors import (SELECTORS, AnyOf, IntervalConfig, IntervalSelector, Selector,
                                     describe_selectors, format_selectors, make_selector, register_selector,
                                     run_selector, sensor_params)
from keyshot_torch.selectors.base import keyframe, non_key
from keyshot_torch.types import Decision

from selector_worlds import ImuModel, id_frame, make_sequence, orbit_path, prism_world


class Delayed(Selector):
    """Test double: key-frames at given indices, each decided ``latency`` frames late."""

    name = "delayed"
    stats_keys = ("held",)

    def __init__(self, keys, latency=2):
        super().__init__()
        self.keys, self.latency = set(keys), latency
        self.reset()

    def reset(self):
        self._held = []
        self.last_stats = {}

    def process(self, obs):
        self._held.append(obs)
        self._record(held=len(self._held))
        out = []
        while len(self._held) > self.latency:
            out.append(self._decide(self._held.pop(0)))
        return out

    def finish(self):
        out = [self._decide(o) for o in self._held]
        self._held = []
        return out

    def _decide(self, obs):
        return keyframe(obs, "delayed") if obs.index in self.keys else non_key(obs)


@pytest.fixture(scope="module")
def orbit_with_imu():
    return make_sequence(prism_world(points_per_side=60), orbit_path(20.0), 60, pixel_noise_px=0.5,
                         imu=ImuModel(), seed=3)


def test_selector_is_abstract():
    with pytest.raises(TypeError):
        Selector()


def test_record_rejects_keys_other_than_the_declared_ones():
    sel = Delayed([])
    with pytest.raises(RuntimeError, match="held"):
        sel._record(held=1, extra=2)


def test_run_selector_collects_one_decision_and_one_stats_record_per_frame():
    frames = [id_frame(i, np.arange(30)) for i in range(7)]
    decisions, stats = run_selector(Delayed([0, 4], latency=2), frames)
    assert [d.index for d in decisions] == list(range(7))
    assert [d.index for d in decisions if d.is_keyframe] == [0, 4]
    assert [s["held"] for s in stats] == [1, 2, 3, 3, 3, 3, 3]


def test_run_selector_detects_a_broken_contract():
    class Skips(Delayed):
        def finish(self):
            return []
    with pytest.raises(RuntimeError, match="do not match"):
        run_selector(Skips([0]), [id_frame(i, np.arange(30)) for i in range(5)])


def test_any_of_merges_children_in_order_with_the_first_firing_reason():
    frames = [id_frame(i, np.arange(30)) for i in range(12)]
    combined = AnyOf([IntervalSelector(IntervalConfig(every_frames=5)), Delayed([0, 3, 5], latency=2)])
    assert combined.latency == 2
    decisions, stats = run_selector(combined, frames)
    assert [d.index for d in decisions] == list(range(12))
    assert [(d.index, d.reason) for d in decisions if d.is_keyframe] == [
        (0, "first"), (3, "delayed"), (5, "interval"), (10, "interval")]
    assert set(stats[0]) == {"interval/frames_since_key", "interval/seconds_since_key", "delayed/held"}
    assert combined.stats_keys == tuple(stats[0])


def test_any_of_emits_only_what_every_child_has_decided():
    combined = AnyOf([IntervalSelector(), Delayed([], latency=2)])
    out = [combined.process(id_frame(i, np.arange(30))) for i in range(3)]
    assert [[d.index for d in o] for o in out] == [[], [], [0]]
    assert [d.index for d in combined.finish()] == [1, 2]


def test_any_of_rejects_duplicate_child_names():
    with pytest.raises(InputError, match="distinct"):
        AnyOf([IntervalSelector(), IntervalSelector()])


# Selectors whose input this geometry-only world lacks keep the same contract in their own tests.
NEEDS_MORE = {"keyshot": "images (tests/test_keyshot_pipeline.py)", "learned": "a trained policy (tests/test_policy.py)"}


@pytest.mark.parametrize("name", sorted(set(SELECTORS) - set(NEEDS_MORE)))
def test_every_registered_selector_keeps_the_contract(name, orbit_with_imu):
    sel = make_selector(name)
    decisions, stats = run_selector(sel, orbit_with_imu)
    assert [d.index for d in decisions] == [o.index for o in orbit_with_imu]
    assert decisions[0] == Decision(0, orbit_with_imu[0].t_ns, True, "first")
    assert all(d.reason is not None for d in decisions if d.is_keyframe)
    assert all(d.reason is None for d in decisions if not d.is_keyframe)
    assert all(tuple(s) == sel.stats_keys for s in stats)
    again, again_stats = run_selector(sel, orbit_with_imu)  # run_selector resets: same answer
    assert again == decisions
    assert repr(again_stats) == repr(stats)
    fresh, _ = run_selector(make_selector(name), orbit_with_imu)
    assert fresh == decisions


def test_make_selector_rejects_unknown_names_and_parameters_by_name():
    with pytest.raises(InputError, match="unknown selector 'orb'.*geometric"):
        make_selector("orb")
    with pytest.raises(InputError, match="balance_windw"):
        make_selector("geometric", {"balance_windw": 2})
    with pytest.raises(InputError, match="sensor"):
        make_selector("orbslam3", {"sensor": "rgbd"})
    with pytest.raises(InputError, match="every_frames"):
        make_selector("interval", {"every_frames": "ten"})
    with pytest.raises(InputError, match="every_frames"):
        make_selector("interval", {"every_frames": 0})


def test_make_selector_applies_parameters():
    sel = make_selector("geometric", {"balance_window": 5, "zone_width_deg": 15})
    assert sel.latency == 5 and sel.config.zone_width_deg == 15.0
    assert make_selector("geometric", {"balance": False}).latency == 0


def test_describe_selectors_lists_every_parameter_with_its_default():
    described = {d["name"]: d for d in describe_selectors()}
    assert set(described) == set(SELECTORS)
    for name, (_, config_cls) in SELECTORS.items():
        params = {p["name"]: p["default"] for p in described[name]["parameters"]}
        defaults = config_cls()
        assert params == {f.name: getattr(defaults, f.name) for f in dataclasses.fields(config_cls)}
    assert described["geometric"]["latency"] == 3
    text = format_selectors()
    assert "geometric" in text and "balance_window" in text and "orbslam3" in text


def test_register_selector_extends_the_registry(monkeypatch):
    monkeypatch.setattr("keyshot_torch.selectors.SELECTORS", dict(SELECTORS))

    @dataclasses.dataclass(frozen=True)
    class EveryConfig:
        every: int = 2

    class Every(IntervalSelector):
        name = "every"

        def __init__(self, config):
            super().__init__(IntervalConfig(every_frames=config.every))

    register_selector("every", Every, EveryConfig)
    decisions, _ = run_selector(make_selector("every", {"every": 3}), [id_frame(i, [1]) for i in range(7)])
    assert [d.index for d in decisions if d.is_keyframe] == [0, 3, 6]
    with pytest.raises(InputError, match="already registered"):
        register_selector("every", Every, EveryConfig)


@pytest.mark.parametrize("stereo, imu, sensor", [(True, False, "stereo"), (True, True, "imu_stereo"),
                                                 (False, False, "monocular"), (False, True, "imu_monocular")])
def test_sensor_params_fill_what_follows_the_sensors_and_keep_given_values(stereo, imu, sensor):
    assert sensor_params("orbslam3", None, stereo=stereo, imu=imu) == {"sensor": sensor}
    assert sensor_params("geometric", {"zone_count": 2}, stereo=stereo, imu=imu) == {"zone_count": 2, "imu": imu}
    assert sensor_params("geometric", {"imu": not imu}, stereo=stereo, imu=imu) == {"imu": not imu}
    assert sensor_params("interval", None, stereo=stereo, imu=imu) == {}


def test_odometry_modes_and_capture_sources_fill_the_same_sensor_defaults():
    from keyshot_torch.capture.session import analytic_params
    from keyshot_torch.evaluation.odometry_run import selector_params_for_mode

    for name in ("orbslam3", "geometric"):
        for mode, imu in (("stereo", False), ("stereo-inertial", True)):
            from_mode = selector_params_for_mode(name, None, mode)
            assert from_mode == analytic_params(name, stereo=True, imu=imu)
            make_selector(name, from_mode)
