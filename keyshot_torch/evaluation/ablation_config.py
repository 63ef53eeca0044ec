"""The ablation grid's configuration (a YAML file, configs/ablation/) and its expansion into cells.

Layout of the file (unknown keys are rejected by name)::

    kind: slam                 # "slam": odometry scored by ATE; "keyshot": the key-shot method scored on labels
    seeds: [0, 1]              # default [0]
    world_seed: 0              # optional: every synthetic world is built from this seed (scene, trajectory,
                               # landmarks) and a cell's seed only redraws the sensor noise (SynthConfig.noise_seed)
                               # and seeds the odometry: N runs of one world, as a paper's protocol
    modes: [stereo, stereo-inertial]   # slam only; default [stereo]; names of the odometry's modes (MODES);
                                       # mono-inertial uses the left camera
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
    sweeps:                    # slam: one variant per value of one parameter, named NAME-VALUE (budget curves)
      - name: orbslam3-ref
        selector: orbslam3
        param: ref_ratio
        values: [0.6, 0.75, 0.9]
        params: {}             # the sweep's other parameters
    variants:                  # keyshot: overrides of KeyShotConfig fields
      - name: affine
        params: {appearance: {motion_model: affine}}
    odometry: {back_end: local-ba}   # slam: OdometryConfig overrides (mode and seed come from the cell)
    baseline: orbslam3         # slam: the variant the relative changes are taken against (default: the first
                               # variant whose selector is orbslam3)
    tolerance: 5               # keyshot: boundary tolerance in frames

The file is read into :class:`AblationFile` by :func:`~keyshot_torch.config.from_dict` (a key set to null takes
its default). Relative paths (sequences, and string parameters that contain a ``/``, such as a policy file) are
resolved by :func:`~keyshot_torch.config.project_path` (the working directory, then the project root of the config
file, the folder holding ``configs/``) and stored absolute, so workers started elsewhere find them. Everything
that can be checked without running is checked at load: selectors are built with their parameters for every mode,
KeyShotConfig overrides are parsed, synthetic configs are read (a slam grid needs a stereo rig, stereo-inertial
and mono-inertial an IMU), keyshot sequences need labels.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

from ..config import Seed, from_dict, load_yaml, project_path
from ..errors import InputError
from ..odometry.config import MODES, OdometryConfig
from .selection import BOUNDARY_TOLERANCE

Kind = Literal["slam", "keyshot"]
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


# ----------------------------------------------------------------------------------------- the file as written

@dataclass(frozen=True)
class SequenceEntry:
    """One entry of ``sequences:`` (a bare path is ``{path: ...}``)."""

    path: str
    name: str | None = None
    synth: dict = field(default_factory=dict)


@dataclass(frozen=True)
class VariantEntry:
    """One entry of ``selectors:`` or ``variants:`` (a bare name is ``{name: ...}``); ``selector``: slam only."""

    name: str
    selector: str | None = None
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SweepEntry:
    """One entry of ``sweeps:``: a variant per value of ``param`` of ``selector`` (slam only)."""

    name: str
    selector: str
    param: str
    values: tuple = ()
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AblationFile:
    """The YAML file (module docstring) with its defaults; :class:`AblationConfig` is it resolved and checked."""

    kind: Kind
    sequences: tuple[SequenceEntry, ...]
    selectors: tuple[VariantEntry, ...] = ()
    variants: tuple[VariantEntry, ...] = ()
    sweeps: tuple[SweepEntry, ...] = ()
    seeds: tuple[Seed, ...] = (0,)
    world_seed: Seed | None = None
    modes: tuple[str, ...] = ("stereo",)
    frames: int | None = None
    odometry: dict = field(default_factory=dict)
    baseline: str | None = None
    tolerance: int = BOUNDARY_TOLERANCE

    def __post_init__(self):
        if self.frames is not None and self.frames < 2:
            raise InputError(f"frames: expected an integer >= 2 or null, got {self.frames!r}")
        if self.tolerance < 0:
            raise InputError(f"tolerance: expected an integer >= 0 (frames), got {self.tolerance!r}")



# ------------------------------------------------------------------------------------------- the resolved grid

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
    ``selector`` is ``"keyshot"``). A variant of a sweep names it (``sweep``) and its value of the swept
    parameter (``sweep_param``, ``sweep_value``)."""

    name: str
    selector: str
    params: dict = field(default_factory=dict)
    sweep: str | None = None
    sweep_param: str | None = None
    sweep_value: float | None = None


@dataclass(frozen=True)
class AblationConfig:
    """The whole grid, from :class:`AblationFile`: paths absolute, every entry checked; ``modes`` is empty for a
    keyshot grid; ``source`` is the file."""

    kind: str
    sequences: tuple[SequenceSpec, ...]
    variants: tuple[VariantSpec, ...]
    seeds: tuple[int, ...]
    modes: tuple[str, ...]
    frames: int | None
    odometry: dict
    baseline: str | None
    tolerance: int
    source: Path | None = None
    world_seed: int | None = None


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

def _absolute_params(params: dict, config_path: Path | None) -> dict:
    """String values that contain a ``/`` and name an existing path become absolute (nested mappings too)."""
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            value = _absolute_params(value, config_path)
        elif isinstance(value, str) and "/" in value:
            value = str(project_path(value, config_path) or value)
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


def synth_config_dict(spec: SequenceSpec, seed: int, frames: int | None, world_seed: int | None = None) -> dict:
    """The SynthConfig mapping of a synthetic sequence for one seed (and frame limit); with ``world_seed`` the
    world comes from that seed and ``seed`` is the noise seed."""
    data = deep_merge(load_yaml(spec.path), spec.synth)
    if world_seed is None:
        data["seed"] = seed
    else:
        data["seed"], data["noise_seed"] = world_seed, seed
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
    inertial = [mode for mode in modes if mode.endswith("-inertial")]
    if kind == "slam" and inertial and not config.imu.enabled:
        raise InputError(f"{where} ({spec.path}): mode {inertial[0]} needs the IMU (imu.enabled: true)")


def _sequence(entry: SequenceEntry, index: int, kind: str, modes: tuple[str, ...], config_path: Path | None
              ) -> SequenceSpec:
    where = f"{config_path or 'ablation config'}: sequences[{index}]"
    path = project_path(entry.path, config_path)
    if path is None:
        raise InputError(f"{where}: sequence {entry.path} not found (neither a synthetic config nor a folder)")
    synthetic = path.is_file()
    if not isinstance(entry.synth, dict) or (entry.synth and not synthetic):
        raise InputError(f"{where}: synth overrides must be a mapping, and only apply to a synthetic config")
    name = _name(entry.name or (path.stem if synthetic else path.name), f"{where}.name")
    spec = SequenceSpec(name, path, synthetic, entry.synth)
    if synthetic:
        _check_synthetic(spec, kind, modes, where)
    elif not ((path / "mav0").is_dir() or path.name == "mav0"):
        raise InputError(f"{where}: {path} is neither a synthetic config (.yaml) nor a EuRoC folder (with mav0/)")
    elif kind == "keyshot" and not (path / "labels.json").is_file():
        raise InputError(f"{where}: {path} has no labels.json, which a keyshot grid scores against")
    return spec


def _variant(entry: VariantEntry, index: int, kind: str, modes: tuple[str, ...], config_path: Path | None,
             key: str) -> VariantSpec:
    where = f"{config_path or 'ablation config'}: {key}[{index}]"
    if kind == "keyshot" and entry.selector is not None:
        raise InputError(f"{where}: 'selector' applies to slam grids only (a keyshot variant is KeyShotConfig "
                         "overrides under params)")
    name = _name(entry.name, f"{where}.name")
    if not isinstance(entry.params, dict):
        raise InputError(f"{where}.params: expected a mapping, got {entry.params!r}")
    params = _absolute_params(entry.params, config_path)
    if kind == "keyshot":
        from ..keyshot.config import KeyShotConfig

        from_dict(KeyShotConfig, params, where=f"{where} ({name}).params")
        return VariantSpec(name, "keyshot", params)
    from ..selectors import make_selector
    from .odometry_run import selector_params_for_mode

    selector = entry.selector or name
    for mode in modes:
        try:
            make_selector(selector, selector_params_for_mode(selector, params, mode))
        except InputError as exc:
            raise InputError(f"{where} ({name}): {exc}") from None
    return VariantSpec(name, selector, params)


def _sweep_variants(entry: SweepEntry, index: int, modes: tuple[str, ...], config_path: Path | None
                    ) -> list[VariantSpec]:
    """The variants of one sweep, each built and checked as a ``selectors:`` entry."""
    where = f"{config_path or 'ablation config'}: sweeps[{index}]"
    _name(entry.name, f"{where}.name")
    if not entry.values:
        raise InputError(f"{where} ({entry.name}).values: expected a non-empty list of numbers")
    if not isinstance(entry.params, dict) or entry.param in entry.params:
        raise InputError(f"{where} ({entry.name}).params: expected a mapping without the swept {entry.param!r}")
    variants = []
    for value in entry.values:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where} ({entry.name}).values: expected numbers, got {value!r}")
        spec = _variant(VariantEntry(f"{entry.name}-{value:g}", entry.selector, {**entry.params, entry.param: value}),
                        index, "slam", modes, config_path, "sweeps")
        variants.append(VariantSpec(spec.name, spec.selector, spec.params, entry.name, entry.param, float(value)))
    return variants


def _unique(items, what: str, where: str):
    names = [item.name for item in items]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"{where}: {what} name(s) {', '.join(repeated)} repeated (give each a distinct name)")
    return tuple(items)


def _as_written(data: dict) -> dict:
    """``data`` in :class:`AblationFile`'s shape: null keys dropped (their default applies), a single seed as a
    list, bare sequence paths and variant names as mappings."""
    data = {key: value for key, value in data.items() if value is not None}
    if "seeds" in data and not isinstance(data["seeds"], list):
        data["seeds"] = [data["seeds"]]
    for key, short in (("sequences", "path"), ("selectors", "name"), ("variants", "name")):
        if isinstance(data.get(key), list):
            data[key] = [{short: e} if isinstance(e, str) else e for e in data[key]]
    return data


def read_ablation_file(data: dict, where: str = "ablation config") -> AblationFile:
    """The mapping of an ablation YAML file as :class:`AblationFile` (types and keys checked, nothing resolved)."""
    return from_dict(AblationFile, _as_written(data), where=where)


def ablation_config_from_dict(data: dict, config_path: str | Path | None = None) -> AblationConfig:
    """Read and check an ablation grid from a mapping (module docstring); errors name the file and entry."""
    config_path = Path(config_path) if config_path is not None else None
    where = str(config_path or "ablation config")
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping, got {type(data).__name__}")
    if data.get("kind") is None:
        raise InputError(f"{where}: kind: expected one of {', '.join(get_args(Kind))}, got None")
    if data.get("sequences") is None:
        raise InputError(f"{where}: sequences: expected a non-empty list")
    f = read_ablation_file(data, where)
    kind = f.kind
    if kind == "keyshot" and (f.sweeps or f.world_seed is not None):
        raise InputError(f"{where}: 'sweeps' and 'world_seed' apply to slam grids only")
    list_key, other_key = ("selectors", "variants") if kind == "slam" else ("variants", "selectors")
    if getattr(f, other_key):
        raise InputError(f"{where}: a {kind} grid lists its variants under {list_key!r}, not {other_key!r}")
    if kind == "keyshot":
        for key in ("modes", "odometry", "baseline"):
            if data.get(key) is not None:
                raise InputError(f"{where}: {key!r} applies to slam grids only")
    modes = f.modes or AblationFile.modes
    if len(set(modes)) != len(modes):
        raise InputError(f"{where}: modes: expected distinct values of {', '.join(MODES)}, got {list(modes)}")
    unknown = [mode for mode in modes if mode not in MODES]
    if kind == "slam" and unknown:
        raise InputError(f"{where}: modes: {unknown[0]!r} is not a mode of this odometry (expected one of "
                         f"{', '.join(MODES)})")
    if not f.seeds:
        raise InputError(f"{where}: seeds: expected a non-empty list of integers, got []")
    if len(set(f.seeds)) != len(f.seeds):
        raise InputError(f"{where}: seeds: repeated values in {list(f.seeds)}")
    if kind == "slam":
        if not isinstance(f.odometry, dict) or {"mode", "seed"} & set(f.odometry):
            raise InputError(f"{where}: odometry: expected a mapping of OdometryConfig fields other than mode "
                             f"and seed (each cell sets those), got {f.odometry!r}")
        for mode in modes:
            from_dict(OdometryConfig, {**f.odometry, "mode": mode}, where=f"{where}: odometry")
    if not f.sequences:
        raise InputError(f"{where}: sequences: expected a non-empty list")
    sequences = _unique([_sequence(e, i, kind, modes, config_path) for i, e in enumerate(f.sequences)], "sequence",
                        where)
    entries = getattr(f, list_key)
    if not entries and not f.sweeps:
        raise InputError(f"{where}: {list_key}: expected a non-empty list")
    swept = [v for i, e in enumerate(f.sweeps) for v in _sweep_variants(e, i, modes, config_path)]
    variants = _unique([_variant(e, i, kind, modes, config_path, list_key) for i, e in enumerate(entries)] + swept,
                       "variant", where)
    baseline = f.baseline
    if baseline is not None and baseline not in [v.name for v in variants]:
        raise InputError(f"{where}: baseline {baseline!r} is not one of the {list_key}: "
                         f"{', '.join(v.name for v in variants)}")
    if baseline is None and kind == "slam":
        baseline = next((v.name for v in variants if v.selector == "orbslam3"), None)
    return AblationConfig(kind, sequences, variants, f.seeds, modes if kind == "slam" else (), f.frames,
                          dict(f.odometry), baseline, f.tolerance,
                          config_path.resolve() if config_path is not None else None, f.world_seed)


def load_ablation_config(path: str | Path) -> AblationConfig:
    """:func:`ablation_config_from_dict` of a YAML file."""
    return ablation_config_from_dict(load_yaml(path), path)
