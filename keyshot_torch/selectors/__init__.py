"""Key-frame selectors behind one interface, and their registry.

``SELECTORS`` maps a name to ``(selector class, config dataclass)``; :func:`make_selector` builds one from a
mapping of parameters (unknown names are rejected by name), :func:`describe_selectors` lists names, parameters and
defaults (for ``keyshot selectors``). A new selector registers itself with :func:`register_selector`.
"""
from __future__ import annotations

import dataclasses
import typing

from ..config import from_dict
from ..errors import InputError
from .base import AnyOf, Selector, run_selector
from .geometric import GeometricConfig, GeometricSelector, ImuSelector, ImuTriggerConfig
from .interval import IntervalConfig, IntervalSelector
from .keyshot import KeyShotConfig, KeyShotSelector
from .learned import LearnedConfig, LearnedSelector
from .orbslam3 import OrbSlam3Config, OrbSlam3Selector
from .vins import VinsConfig, VinsSelector

SELECTORS: dict[str, tuple[type[Selector], type]] = {
    GeometricSelector.name: (GeometricSelector, GeometricConfig),
    OrbSlam3Selector.name: (OrbSlam3Selector, OrbSlam3Config),
    VinsSelector.name: (VinsSelector, VinsConfig),
    IntervalSelector.name: (IntervalSelector, IntervalConfig),
    ImuSelector.name: (ImuSelector, ImuTriggerConfig),
    LearnedSelector.name: (LearnedSelector, LearnedConfig),
    KeyShotSelector.name: (KeyShotSelector, KeyShotConfig),
}


def register_selector(name: str, selector_cls: type[Selector], config_cls: type) -> None:
    """Add a selector to the registry; ``selector_cls(config)`` must build it from a ``config_cls`` instance."""
    if name in SELECTORS:
        raise InputError(f"selector {name!r} is already registered")
    if not dataclasses.is_dataclass(config_cls):
        raise InputError(f"selector {name!r}: the config class {config_cls.__name__} must be a dataclass")
    SELECTORS[name] = (selector_cls, config_cls)


def make_selector(name: str, config: dict | None = None) -> Selector:
    """Build the selector ``name`` with parameters ``config`` (None or missing keys: the defaults).

    Raises:
        InputError: for an unknown selector name or parameter, or a parameter of the wrong type or range.
    """
    if name not in SELECTORS:
        raise InputError(f"unknown selector {name!r}; known selectors: {', '.join(sorted(SELECTORS))}")
    selector_cls, config_cls = SELECTORS[name]
    return selector_cls(from_dict(config_cls, config, where=f"selector {name}"))


def sensor_params(name: str, params: dict | None, *, stereo: bool, imu: bool) -> dict:
    """``params`` of selector ``name`` with the values that follow the sensors filled in where they are unset:
    ORB-SLAM3's ``sensor`` (``stereo`` or ``monocular``, ``imu_`` first with an IMU) and the geometric selector's
    IMU trigger (on with an IMU). The odometry's mode and a capture's source both come through here."""
    params = dict(params or {})
    if name == OrbSlam3Selector.name:
        params.setdefault("sensor", ("imu_" if imu else "") + ("stereo" if stereo else "monocular"))
    elif name == GeometricSelector.name:
        params.setdefault("imu", imu)
    return params


def describe_selectors() -> list[dict]:
    """One entry per registered selector: ``name``, ``summary`` (first docstring line), ``parameters`` (a list
    of ``{"name", "type", "default"}``) and ``latency`` (frames, with the default parameters)."""
    described = []
    for name, (selector_cls, config_cls) in SELECTORS.items():
        hints = typing.get_type_hints(config_cls)
        defaults = config_cls()
        parameters = [{"name": f.name, "type": _type_name(hints[f.name]), "default": getattr(defaults, f.name)}
                      for f in dataclasses.fields(config_cls)]
        summary = (selector_cls.__doc__ or "").strip().splitlines()[0] if selector_cls.__doc__ else ""
        described.append({"name": name, "summary": summary, "latency": selector_cls(defaults).latency,
                          "parameters": parameters})
    return described


def format_selectors() -> str:
    """:func:`describe_selectors` as plain text, one block per selector."""
    lines = []
    for entry in describe_selectors():
        lines.append(f"{entry['name']}  (latency {entry['latency']} frames)  {entry['summary']}")
        width = max((len(p["name"]) for p in entry["parameters"]), default=0)
        for p in entry["parameters"]:
            lines.append(f"    {p['name']:<{width}}  {p['type']:<28} default {p['default']!r}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _type_name(tp) -> str:
    text = tp.__name__ if isinstance(tp, type) else str(tp)
    return text.replace("typing.", "")


__all__ = [
    "AnyOf", "GeometricConfig", "GeometricSelector", "ImuSelector", "ImuTriggerConfig", "IntervalConfig",
    "IntervalSelector", "OrbSlam3Config", "OrbSlam3Selector", "SELECTORS", "Selector", "VinsConfig",
    "VinsSelector", "describe_selectors", "format_selectors", "make_selector", "register_selector",
    "run_selector", "sensor_params",
]
