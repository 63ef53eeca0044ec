"""The ablation grid's configuration (a YAML file, configs/ablation/) and its expansion into cells.

Layout of the file (unknown keys are rejected by name)::

    kind: slam                 # "slam": odometry scored by ATE; "keyshot": the key-shot method scored on labels
    seeds: [0, 1]              # default [0]
    modes: [stereo, stereo-inertial]   # slam only; default [stereo]
    frames: 400                # optional: only the first frames of every sequence (worlds are generated cut)
    sequences:
      - configs/synth/euroc_mh01.yaml            # a synthetic world config, generated per seed on demand
      - path: configs/synth/euroc_v101.yaml      # ... with a name and overrides of SynthConfig fields
        name: v101
        synth: {euroc: {start_s: 5.0}}
      - ../shared/data/euroc_micro_V1_01         # a EuRoC folder (the seed only seeds the odometry)
    selectors:                 # slam: one entry per variant; `selector` is the registry name (default: name)
      - name: geometric-no-balance
        selector: geometric
        params: {balance: false}
    variants:                  # keyshot: overrides of KeyShotConfig fields
      - name: affine
        params: {appearance: {motion_model: affine}}
    odometry: {back_end: local-ba}   # slam: OdometryConfig overrides (mode and seed come from the cell)
    baseline: orbslam3         # slam: the variant the relative changes are taken against (default: the first
                               # variant whose selector is orbslam3)
    tolerance: 5               # keyshot: boundary tolerance in frames

Relative paths (sequences, and string parameters that contain a ``/``, such as a policy file) are resolved
against the working directory, then the project root of the config file (the folder holding ``configs/``),
and stored absolute, so workers started elsewhere find them. Everything that can be checked without running
is checked at load: selectors are built with their parameters for every mode, KeyShotConfig overrides are
parsed, synthetic configs are read (a slam grid needs a stereo rig, stereo-inertial an IMU), keyshot
sequences need labels.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..config import from_dict, load_yaml
from ..errors import InputError
from ..odometry.config import MODES, OdometryConfig

KINDS = ("slam", "keyshot")
TOP_LEVEL_KEYS = ("kind", "seeds", "modes", "frames", "sequences", "selectors", "variants", "odometry", "baseline",
                  "tolerance")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of the grid: a synthetic world config (``synthetic``, with ``synth`` overrides) or a EuRoC
    folder; ``path`` is absolute."""

    name: str
    path: Path
    synthetic: bool
    synth: dict = field(default_factory=dict)


@dataclass(frozen=True)
class VariantSpec:
    """One row of the results: a selector (slam) with parameter overrides, or KeyShotConfig overrides (keyshot,
    ``selector`` is ``"keyshot"``)."""

    name: str
    selector: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AblationConfig:
    """The whole grid; see the module docstring for the YAML layout."""

    kind: str
    sequences: tuple[SequenceSpec, ...]
    variants: tuple[VariantSpec, ...]
    seeds: tuple[int, ...] = (0,)
    modes: tuple[str, ...] = ("stereo",)
    frames: int | None = None
    odometry: dict = field(default_factory=dict)
    baseline: str | None = None
    tolerance: int = 5
    source: Path | None = None


@dataclass(frozen=True)
class Cell:
    """One run of the grid. ``mode`` is None for keyshot grids. ``name`` is unique and safe as a file name."""

    variant: VariantSpec
    sequence: SequenceSpec
    seed: int
    mode: str | None

    @property
    def name(self) -> str:
        parts = [self.variant.name, self.sequence.name, f"seed{self.seed}"]
        return "__".join(parts + ([self.mode] if self.mode else []))


def expand_cells(config: AblationConfig) -> list[Cell]:
    """Every cell of the grid: variants x sequences x seeds (x modes), in the order sequence, seed, mode, variant
    (so the cells of one world are next to each other)."""
    modes = config.modes if config.kind == "slam" else (None,)
    return [Cell(variant, sequence, seed, mode) for sequence in config.sequences for seed in config.seeds
            for mode in modes for variant in config.variants]


# ------------------------------------------------------------------------------------------------ loading

def _project_roots(config_path: Path | None) -> list[Path]:
    roots = [Path.cwd()]
    if config_path is not None:
        roots += [p for p in Path(config_path).resolve().parents if (p / "configs").is_dir()][:1]
    roots.append(Path(__file__).resolve().parents[2])
    return roots


def resolve_path(path: str, config_path: Path | None) -> Path | None:
    """``path`` made absolute (module docstring), or None when it exists nowhere."""
    candidate = Path(path).expanduser()
    if candidate.is_absolute():
        return candidate if candidate.exists() else None
    for root in _project_roots(config_path):
        if (root / candidate).exists():
            return (root / candidate).resolve()
    return None


def _absolute_params(params: dict, config_path: Path | None) -> dict:
    """String values that contain a ``/`` and name an existing path become absolute (nested mappings too)."""
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            value = _absolute_params(value, config_path)
        elif isinstance(value, str) and "/" in value:
            value = str(resolve_path(value, config_path) or value)
        out[key] = value
    return out


def deep_merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` applied; nested mappings are merged key by key."""
    merged = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _name(value, where: str) -> str:
    if not isinstance(value, str) or not NAME_PATTERN.match(value):
        raise InputError(f"{where}: expected a name of letters, digits and . _ + - (it names files), got {value!r}")
    return value


def _int_list(value, where: str, default: tuple[int, ...]) -> tuple[int, ...]:
    if value is None:
        return default
    values = value if isinstance(value, list) else [value]
    if not values or any(isinstance(v, bool) or not isinstance(v, int) for v in values):
        raise InputError(f"{where}: expected a non-empty list of integers, got {value!r}")
    if len(set(values)) != len(values):
        raise InputError(f"{where}: repeated values in {value!r}")
    return tuple(values)


def synth_config_dict(spec: SequenceSpec, seed: int, frames: int | None) -> dict:
    """The SynthConfig mapping of a synthetic sequence for one seed (and frame limit)."""
    data = deep_merge(load_yaml(spec.path), spec.synth)
    data["seed"] = seed
    if frames is not None:
        data["frames"] = min(frames, data["frames"]) if data.get("frames") else frames
    return data


def _check_synthetic(spec: SequenceSpec, kind: str, modes: tuple[str, ...], where: str) -> None:
    from ..synth.config import SynthConfig
    from ..synth.generate import resolve_data_path

    config = from_dict(SynthConfig, synth_config_dict(spec, 0, None), where=f"{where} ({spec.path})")
    if config.trajectory == "euroc":
        resolve_data_path(config.euroc.groundtruth, spec.path)
    if kind == "slam" and not config.rig.stereo:
        raise InputError(f"{where} ({spec.path}): a slam grid needs a stereo rig (rig.stereo: true)")
    if kind == "slam" and "stereo-inertial" in modes and not config.imu.enabled:
        raise InputError(f"{where} ({spec.path}): mode stereo-inertial needs the IMU (imu.enabled: true)")


def _sequence(entry, index: int, kind: str, modes: tuple[str, ...], config_path: Path | None) -> SequenceSpec:
    where = f"{config_path or 'ablation config'}: sequences[{index}]"
    if isinstance(entry, str):
        entry = {"path": entry}
    if not isinstance(entry, dict) or "path" not in entry:
        raise InputError(f"{where}: expected a path or a mapping with path (and name, synth), got {entry!r}")
    unknown = sorted(set(entry) - {"path", "name", "synth"})
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; known keys: path, name, synth")
    path = resolve_path(str(entry["path"]), config_path)
    if path is None:
        raise InputError(f"{where}: sequence {entry['path']} not found (neither a synthetic config nor a folder)")
    synthetic = path.is_file()
    synth = entry.get("synth") or {}
    if not isinstance(synth, dict) or (synth and not synthetic):
        raise InputError(f"{where}: synth overrides must be a mapping, and only apply to a synthetic config")
    name = _name(entry.get("name", path.stem if synthetic else path.name), f"{where}.name")
    spec = SequenceSpec(name, path, synthetic, synth)
    if synthetic:
        _check_synthetic(spec, kind, modes, where)
    elif not ((path / "mav0").is_dir() or path.name == "mav0"):
        raise InputError(f"{where}: {path} is neither a synthetic config (.yaml) nor a EuRoC folder (with mav0/)")
    elif kind == "keyshot" and not (path / "labels.json").is_file():
        raise InputError(f"{where}: {path} has no labels.json, which a keyshot grid scores against")
    return spec


def _variant(entry, index: int, kind: str, modes: tuple[str, ...], config_path: Path | None,
             key: str) -> VariantSpec:
    where = f"{config_path or 'ablation config'}: {key}[{index}]"
    if isinstance(entry, str):
        entry = {"name": entry}
    if not isinstance(entry, dict) or "name" not in entry:
        raise InputError(f"{where}: expected a name or a mapping with name (and params), got {entry!r}")
    known = {"name", "params"} | ({"selector"} if kind == "slam" else set())
    unknown = sorted(set(entry) - known)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(sorted(known))}")
    name = _name(entry["name"], f"{where}.name")
    params = entry.get("params") or {}
    if not isinstance(params, dict):
        raise InputError(f"{where}.params: expected a mapping, got {params!r}")
    params = _absolute_params(params, config_path)
    if kind == "keyshot":
        from ..keyshot.config import KeyShotConfig

        from_dict(KeyShotConfig, params, where=f"{where} ({name}).params")
        return VariantSpec(name, "keyshot", params)
    from ..selectors import make_selector
    from .odometry_run import selector_params_for_mode

    selector = entry.get("selector", name)
    for mode in modes:
        try:
            make_selector(selector, selector_params_for_mode(selector, params, mode))
        except InputError as exc:
            raise InputError(f"{where} ({name}): {exc}") from None
    return VariantSpec(name, selector, params)


def _unique(items, what: str, where: str):
    names = [item.name for item in items]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"{where}: {what} name(s) {', '.join(repeated)} repeated (give each a distinct name)")
    return tuple(items)


def ablation_config_from_dict(data: dict, config_path: str | Path | None = None) -> AblationConfig:
    """Read and check an ablation grid from a mapping (module docstring); errors name the file and entry."""
    config_path = Path(config_path) if config_path is not None else None
    where = str(config_path or "ablation config")
    unknown = sorted(set(data) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(TOP_LEVEL_KEYS)}")
    kind = data.get("kind")
    if kind not in KINDS:
        raise InputError(f"{where}: kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    list_key, other_key = ("selectors", "variants") if kind == "slam" else ("variants", "selectors")
    if other_key in data:
        raise InputError(f"{where}: a {kind} grid lists its variants under {list_key!r}, not {other_key!r}")
    if kind == "keyshot":
        for key in ("modes", "odometry", "baseline"):
            if key in data:
                raise InputError(f"{where}: {key!r} applies to slam grids only")
    modes = tuple(data.get("modes") or ("stereo",))
    bad_modes = [m for m in modes if m not in MODES]
    if bad_modes or len(set(modes)) != len(modes):
        raise InputError(f"{where}: modes: expected distinct values of {', '.join(MODES)}, got {list(modes)}")
    frames = data.get("frames")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames < 2):
        raise InputError(f"{where}: frames: expected an integer >= 2 or null, got {frames!r}")
    tolerance = data.get("tolerance", 5)
    if isinstance(tolerance, bool) or not isinstance(tolerance, int) or tolerance < 0:
        raise InputError(f"{where}: tolerance: expected an integer >= 0 (frames), got {tolerance!r}")
    odometry = data.get("odometry") or {}
    if kind == "slam":
        if not isinstance(odometry, dict) or {"mode", "seed"} & set(odometry):
            raise InputError(f"{where}: odometry: expected a mapping of OdometryConfig fields other than mode "
                             f"and seed (each cell sets those), got {odometry!r}")
        for mode in modes:
            from_dict(OdometryConfig, {**odometry, "mode": mode}, where=f"{where}: odometry")
    entries = data.get("sequences")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{where}: sequences: expected a non-empty list")
    sequences = _unique([_sequence(e, i, kind, modes, config_path) for i, e in enumerate(entries)], "sequence",
                        where)
    entries = data.get(list_key)
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{where}: {list_key}: expected a non-empty list")
    variants = _unique([_variant(e, i, kind, modes, config_path, list_key) for i, e in enumerate(entries)],
                       "variant", where)
    baseline = data.get("baseline")
    if baseline is not None and baseline not in [v.name for v in variants]:
        raise InputError(f"{where}: baseline {baseline!r} is not one of the {list_key}: "
                         f"{', '.join(v.name for v in variants)}")
    if baseline is None and kind == "slam":
        baseline = next((v.name for v in variants if v.selector == "orbslam3"), None)
    return AblationConfig(kind, sequences, variants, _int_list(data.get("seeds"), f"{where}: seeds", (0,)),
                          modes if kind == "slam" else (), frames, dict(odometry), baseline, tolerance,
                          config_path.resolve() if config_path is not None else None)


def load_ablation_config(path: str | Path) -> AblationConfig:
    """:func:`ablation_config_from_dict` of a YAML file."""
    return ablation_config_from_dict(load_yaml(path), path)
