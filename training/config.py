"""Configuration of policy training (``configs/train/policy.yaml``). Defaults live here and nowhere else.

Sequences: each :class:`SequenceSet` names a base synthetic-world config and the seeds (and, for EuRoC playback,
the crop windows) of its worlds; every (seed, window) pair is one sequence. The splits use disjoint seeds, so the
test sequences are worlds (scenes, and for hand-held scripts also trajectories) never seen in training.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from keyshot_torch.config import Seed, to_dict
from keyshot_torch.errors import InputError
from keyshot_torch.policy.features import check_threshold
from keyshot_torch.selectors.geometric import GeometricConfig
from keyshot_torch.selectors.learned import LearnedConfig


DEFAULT_CONFIG = Path("configs/train/policy.yaml")
"""The training recipe ``keyshot train`` and ``python -m training`` read unless told otherwise."""


@dataclass(frozen=True)
class SequenceSet:
    """Worlds built from the synth config ``synth`` (a path), one per seed and EuRoC window.

    ``start_s`` and ``duration_s`` crop EuRoC playback (empty / None: the synth config's own crop); ``frames`` cuts
    every sequence to its first frames (None: whole).
    """

    synth: str = "configs/synth/handheld.yaml"
    seeds: tuple[Seed, ...] = (0,)
    start_s: tuple[float, ...] = ()
    duration_s: float | None = None
    frames: int | None = None

    def __post_init__(self):
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise InputError(f"seeds: expected a non-empty list of distinct seeds, got {list(self.seeds)}")
        if self.duration_s is not None and self.duration_s <= 0:
            raise InputError(f"duration_s: expected a duration > 0 or null, got {self.duration_s}")
        if self.frames is not None and self.frames < 2:
            raise InputError(f"frames: expected at least 2 frames or null, got {self.frames}")


@dataclass(frozen=True)
class DataConfig:
    """Sequences per split. ``depth_scale`` is the down-scaling of the depth map used for the occlusion test of the
    train and val sequences (see :mod:`training.datamodule`); the test sequences use ``test_depth_scale`` (1: exactly
    the oracle's observations). Datasets are cached under ``cache_dir`` (relative to the working directory);
    ``batch_size`` counts segments."""

    train: tuple[SequenceSet, ...] = (SequenceSet(seeds=(1, 2, 3, 4)),)
    val: tuple[SequenceSet, ...] = (SequenceSet(seeds=(50,)),)
    test: tuple[SequenceSet, ...] = (SequenceSet(seeds=(100, 101)),)
    depth_scale: int = 4
    test_depth_scale: int = 1
    cache_dir: str = "out/policy_cache"
    batch_size: int = 64

    def __post_init__(self):
        if min(self.depth_scale, self.test_depth_scale, self.batch_size) < 1:
            raise InputError("data: depth_scale, test_depth_scale and batch_size must be >= 1")
        if not self.train:
            raise InputError("data.train: expected at least one sequence set")


@dataclass(frozen=True)
class ModelConfig:
    """Size of :class:`~keyshot_torch.policy.model.KeyframePolicyNet`."""

    hidden_size: int = 32
    head_size: int = 32

    def __post_init__(self):
        if min(self.hidden_size, self.head_size) < 1:
            raise InputError(f"model: expected hidden_size and head_size >= 1, got {self.hidden_size}, "
                             f"{self.head_size}")


@dataclass(frozen=True)
class OptimConfig:
    """Adam with weight decay. ``pos_weight`` weights the key-frame class in the BCE (None: the negative /
    positive ratio of the teacher-labelled training frames, raised to ``pos_weight_power``)."""

    lr: float = 3e-3
    weight_decay: float = 1e-4
    pos_weight: float | None = None
    pos_weight_power: float = 0.5

    def __post_init__(self):
        if not (self.lr > 0 and self.weight_decay >= 0 and self.pos_weight_power >= 0
                and (self.pos_weight is None or self.pos_weight > 0)):
            raise InputError("optim: expected lr > 0, weight_decay >= 0, pos_weight > 0 or null and "
                             f"pos_weight_power >= 0, got {self.lr}, {self.weight_decay}, {self.pos_weight}, "
                             f"{self.pos_weight_power}")


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger: after epoch ``first_epoch`` and then every ``every_epochs`` epochs (``rounds`` times), the student is
    rolled out on the training sequences (key-frame when its probability exceeds ``threshold``), the teacher
    relabels the frames given the student's key-frames, and those segments join the training set."""

    rounds: int = 2
    first_epoch: int = 15
    every_epochs: int = 5
    threshold: float = LearnedConfig.threshold

    def __post_init__(self):
        if self.rounds < 0 or self.first_epoch < 1 or self.every_epochs < 1:
            raise InputError("dagger: expected rounds >= 0, first_epoch >= 1 and every_epochs >= 1")
        check_threshold(self.threshold, "dagger.threshold")


@dataclass(frozen=True)
class TrainerConfig:
    """Passed to ``lightning.Trainer`` (which checks the names of ``accelerator``, ``strategy`` and ``precision``).
    ``max_epochs`` is a number of epochs >= 1 (Lightning's -1, "no end", is refused)."""

    accelerator: str = "cpu"
    devices: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    max_epochs: int = 25
    log_every_n_steps: int = 5
    gradient_clip_val: float = 1.0
    deterministic: bool = True

    def __post_init__(self):
        bad = [name for name, ok in (("devices", self.devices >= 1), ("max_epochs", self.max_epochs >= 1),
                                     ("log_every_n_steps", self.log_every_n_steps >= 1),
                                     ("gradient_clip_val", self.gradient_clip_val >= 0)) if not ok]
        if bad:
            raise InputError(f"trainer: expected devices, max_epochs and log_every_n_steps >= 1 and "
                             f"gradient_clip_val >= 0; out of range: {', '.join(bad)}")


@dataclass(frozen=True)
class EvaluationConfig:
    """Held-out scoring: key-frames matched one to one within ``tolerance`` frames."""

    tolerance: int = 2
    threshold: float = LearnedConfig.threshold

    def __post_init__(self):
        if self.tolerance < 0:
            raise InputError(f"evaluation.tolerance: expected a number of frames >= 0, got {self.tolerance}")
        check_threshold(self.threshold, "evaluation.threshold")


@dataclass(frozen=True)
class TrainConfig:
    """Everything ``keyshot train`` needs. ``threads`` sets ``torch.set_num_threads``; ``seed`` seeds torch, numpy
    and Python (``lightning.seed_everything``)."""

    seed: Seed = 0
    threads: int = 1

    def __post_init__(self):
        if self.threads < 1:
            raise InputError(f"threads: expected >= 1, got {self.threads}")
    teacher: GeometricConfig = field(default_factory=GeometricConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    dagger: DaggerConfig = field(default_factory=DaggerConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)


def config_hash(config) -> str:
    """A short stable hash of a dataclass config (its YAML form): 16 hex digits of SHA-256."""
    text = yaml.safe_dump(to_dict(config), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]

