"""Dataclass configs <-> YAML.

Each stage defines its own frozen dataclass config next to its code; its field defaults are the only place
a default lives. This module turns YAML mappings into those dataclasses (nested dataclasses, tuples and
optionals included), rejecting unknown keys by name, and writes them back. :func:`project_path` resolves the
paths that configs name.

Checks every field gets from :func:`from_dict`, whatever its class: a ``float`` is a finite number (``nan`` and
``inf`` are refused unless the field is ``Annotated[float, ALLOW_INF]``), an ``int`` fits in 64 bits, and a field
annotated with :class:`Bounds` (e.g. :data:`Seed`) lies within them. YAML is read with :func:`parse_yaml`, which
also reads the YAML 1.2 numbers that PyYAML's YAML 1.1 rules leave as strings (``1e-2``, ``5E3``, ``1.0e5``).
"""
from __future__ import annotations

import copy
import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, TypeVar

import yaml

from .errors import FormatError, InputError

C = TypeVar("C")

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""The source checkout (or editable install) that holds ``keyshot_torch/`` and the shipped ``configs/``."""

INT_LIMIT = 2 ** 63
"""Integers in a config must lie in ``[-INT_LIMIT, INT_LIMIT)``: they end up in numpy int64 arrays."""

SEED_MAX = 2 ** 32 - 1
"""The largest seed: numpy takes any non-negative integer, Lightning's ``seed_everything`` at most this."""


@dataclass(frozen=True)
class Bounds:
    """Inclusive bounds of a number field, checked by :func:`from_dict`: ``Annotated[int, Bounds(0, 9)]``."""

    low: float | None = None
    high: float | None = None
    what: str = "a number"

    def describe(self) -> str:
        if self.low is not None and self.high is not None:
            return f"{self.what} in {self.low}..{self.high}"
        return f"{self.what} {'>= ' + str(self.low) if self.low is not None else '<= ' + str(self.high)}"


ALLOW_INF = "allow_inf"
"""``Annotated[float, ALLOW_INF]``: a float field that accepts ``inf`` and ``-inf`` (never ``nan``)."""

Seed = Annotated[int, Bounds(0, SEED_MAX, "a seed (integer)")]
"""The type of every seed field."""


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


def require(config: Any, ok: bool, field: str, expected: str) -> None:
    """A config's range check: unless ``ok``, raise :class:`InputError` ``"ClassName.field: expected ..., got ..."``."""
    if not ok:
        raise InputError(f"{type(config).__name__}.{field}: expected {expected}, got {getattr(config, field)!r}")


def from_dict(cls: type[C], data: dict | None, *, where: str = "config") -> C:
    """Build dataclass ``cls`` from a mapping; unknown keys raise :class:`InputError` naming them."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping for {cls.__name__}, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(k if isinstance(k, str) else _show(k) for k in data if not (isinstance(k, str) and k in fields))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
                         f"known keys: {', '.join(fields)}")
    hints = typing.get_type_hints(cls, include_extras=True)
    values = {name: check_value(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise InputError(f"{where}: {exc}") from None


def check_value(tp: Any, value: Any, where: str) -> Any:
    """``value`` read as type ``tp`` (a field's annotation) with the checks of the module docstring.

    Raises:
        InputError: naming ``where`` and what was expected.
    """
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Annotated:
        return _annotated(args[0], args[1:], value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        last_error = None
        for arg in non_none:
            try:
                return check_value(arg, value, where)
            except InputError as exc:
                last_error = exc
        raise last_error or InputError(f"{where}: cannot read {_show(value)}")
    if dataclasses.is_dataclass(tp):
        return value if isinstance(value, tp) else from_dict(tp, value, where=where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(check_value(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise InputError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(check_value(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is typing.Literal:
        if not any(type(value) is type(a) and value == a for a in args):
            raise InputError(f"{where}: expected one of {', '.join(map(repr, args))}, got {_show(value)}")
        return value
    if tp is float:
        return _float(value, where, allow_inf=False)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {_show(value)}")
        if not -INT_LIMIT <= value < INT_LIMIT:
            raise InputError(f"{where}: expected an integer that fits in 64 bits, got {_show(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {_show(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {_show(value)}")
        return value
    return value


def _annotated(base: Any, extras: tuple, value: Any, where: str) -> Any:
    value = _float(value, where, allow_inf=ALLOW_INF in extras) if base is float else check_value(base, value, where)
    for bounds in (e for e in extras if isinstance(e, Bounds)):
        if (bounds.low is not None and value < bounds.low) or (bounds.high is not None and value > bounds.high):
            raise InputError(f"{where}: expected {bounds.describe()}, got {_show(value)}")
    return value


def _float(value: Any, where: str, allow_inf: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {_show(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if math.isnan(number) or (math.isinf(number) and not allow_inf):
        raise InputError(f"{where}: expected a finite number, got {_show(value)}")
    return number


def _show(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (an error message stays one short line)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10 ** 30:
        return f"an integer of {len(str(abs(value))) if value.bit_length() < 14000 else 'over 4000'} digits"
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def to_dict(config: Any) -> dict:
    """Plain YAML-ready mapping of a dataclass config (tuples become lists)."""
    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return plain(config)


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading YAML 1.2 floats that YAML 1.1 leaves as strings (:func:`parse_yaml`)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"), list("-+0123456789."))


class YamlError(Exception):
    """Raised by :func:`parse_yaml`: ``problem`` and the 1-based ``line`` (None when unknown)."""

    def __init__(self, problem: str, line: int | None):
        super().__init__(problem)
        self.problem, self.line = problem, line


def parse_yaml(text: str) -> Any:
    """YAML text (safe types only) -> Python values; ``1e-2`` is a float as in YAML 1.2.

    Raises:
        YamlError: invalid YAML, or a value the safe constructors refuse (a 5000-digit integer, a date
            ``2020-13-45``, nesting deeper than Python's recursion limit).
    """
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise YamlError(str(getattr(exc, "problem", None) or exc), None if line is None else line + 1) from None
    except (ValueError, OverflowError) as exc:
        raise YamlError(f"bad value ({exc})", None) from None
    except RecursionError:
        raise YamlError("nested too deeply", None) from None


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or a syntax error raises with the file (and line) named."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: config file not found")
    try:
        data = parse_yaml(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise FormatError(path, "not a UTF-8 text file") from None
    except YamlError as exc:
        raise FormatError(path, f"invalid YAML ({exc.problem})", exc.line) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise FormatError(path, "expected a mapping at the top level")
    return data


def parse_overrides(items: list[str], option: str = "--set") -> dict:
    """``KEY=VALUE`` strings -> ``{dotted key: value}``; each VALUE is read as YAML (:func:`parse_yaml`)."""
    overrides = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key or any(not part for part in key.split(".")):
            raise InputError(f"{option} {item}: expected KEY=VALUE with a dotted KEY, e.g. dagger.rounds=0")
        try:
            overrides[key] = parse_yaml(text)
        except YamlError as exc:
            raise InputError(f"{option} {item}: invalid YAML value ({exc.problem})") from None
    return overrides


def apply_overrides(data: dict, overrides: dict) -> dict:
    """A copy of ``data`` with dotted-key ``overrides`` (``{"dagger.rounds": 0}``) set, creating mappings on the
    way; a key under a value that is not a mapping raises :class:`InputError`."""
    data = copy.deepcopy(data)
    for dotted, value in overrides.items():
        node = data
        *parents, leaf = dotted.split(".")
        for depth, key in enumerate(parents):
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise InputError(f"override {dotted}: {'.'.join(parents[:depth + 1])} is not a mapping")
        node[leaf] = value
    return data


def load_config(cls: type[C], path: str | Path | None = None, **overrides: Any) -> C:
    """Load ``cls`` from a YAML file (or its defaults when ``path`` is None), with top-level fields replaced by
    ``overrides``; the overrides get the same checks as the file's values."""
    data = load_yaml(path) if path is not None else {}
    where = str(path) if path is not None else cls.__name__
    return from_dict(cls, {**data, **overrides}, where=where)


def save_config(config: Any, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
