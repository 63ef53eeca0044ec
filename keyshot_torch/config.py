"""Dataclass configs <-> YAML.

Each stage defines its own frozen dataclass config next to its code; its field defaults are the only place
a default lives. This module turns YAML mappings into those dataclasses (nested dataclasses, tuples and
optionals included), rejecting unknown keys by name, and writes them back. :func:`project_path` resolves the
paths that configs name.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from .errors import FormatError, InputError

C = TypeVar("C")

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""The source checkout (or editable install) that holds ``keyshot_torch/`` and the shipped ``configs/``."""


def project_path(path: str | Path, config_path: str | Path | None = None) -> Path | None:
    """A path named in a config, made absolute; None when it exists nowhere.

    An absolute path is taken as it is; a relative one is looked for under the working directory, then under each
    folder above ``config_path`` that holds a ``configs/`` folder (the config's project root), then under
    :data:`PROJECT_ROOT`, and the first that exists is returned.
    """
    candidate = Path(path).expanduser()
    if candidate.is_absolute():
        return candidate if candidate.exists() else None
    roots = [Path.cwd()]
    if config_path is not None:
        roots += [p for p in Path(config_path).resolve().parents if (p / "configs").is_dir()]
    roots.append(PROJECT_ROOT)
    for root in roots:
        if (root / candidate).exists():
            return (root / candidate).resolve()
    return None


def from_dict(cls: type[C], data: dict | None, *, where: str = "config") -> C:
    """Build dataclass ``cls`` from a mapping; unknown keys raise :class:`InputError` naming them."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping for {cls.__name__}, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
                         f"known keys: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    values = {name: _coerce(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {exc}") from None


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        last_error = None
        for arg in non_none:
            try:
                return _coerce(arg, value, where)
            except InputError as exc:
                last_error = exc
        raise last_error or InputError(f"{where}: cannot read {value!r}")
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where=where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise InputError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is typing.Literal:
        if value not in args:
            raise InputError(f"{where}: expected one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def to_dict(config: Any) -> dict:
    """Plain YAML-ready mapping of a dataclass config (tuples become lists)."""
    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return plain(config)


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or a syntax error raises with the file (and line) named."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise FormatError(path, f"invalid YAML ({getattr(exc, 'problem', exc)})",
                          None if line is None else line + 1) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise FormatError(path, "expected a mapping at the top level")
    return data


def load_config(cls: type[C], path: str | Path | None = None, **overrides: Any) -> C:
    """Load ``cls`` from a YAML file (or its defaults when ``path`` is None), then apply overrides."""
    data = load_yaml(path) if path is not None else {}
    where = str(path) if path is not None else cls.__name__
    config = from_dict(cls, data, where=where)
    return dataclasses.replace(config, **overrides) if overrides else config


def save_config(config: Any, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
