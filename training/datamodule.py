"""Labelled sequences for policy training: synthetic worlds seen by the oracle, labelled by the geometric teacher.

Fast sequence building. ``generate_world`` renders every image (tens to hundreds of ms per frame here), but the
policy's features need only the 2D tracks and the IMU and the teacher needs only the map points, the pose and the
IMU. :func:`simulate_sequence` therefore builds the same world as ``generate_world`` (``build_world``, the same
random streams for the landmarks and the IMU) and renders only a depth and quad-index map at ``1 / depth_scale``
of the resolution for the occlusion test of ``visible_landmarks``; pixel positions are then exact full-resolution
projections. The visible sets equal the oracle's except for landmarks within about ``depth_scale / 2`` pixels of a
silhouette (about 2 % of the observations at scale 4, at about 5 ms per frame instead of 50-500 ms).

Cache: every sequence is stored as ``<cache_dir>/<name>-<hash>.npz``, the hash taken over the sequence's
synthetic-world config, the depth scale and :data:`DATA_VERSION`; teacher labels and features are recomputed from
it (a few seconds).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from keyshot_torch.config import load_config, to_dict
from keyshot_torch.files import write_atomic
from keyshot_torch.synth.config import RenderConfig, SynthConfig
from keyshot_torch.synth.generate import build_world, resolve_data_path
from keyshot_torch.synth.imu import synthesize_imu
from keyshot_torch.synth.render import Renderer, visible_landmarks
from keyshot_torch.synth.scene import sample_landmarks
from keyshot_torch.types import Camera, FrameObservation, ImuSamples

from .config import DataConfig, SequenceSet, TrainConfig, config_hash
from .labels import segments, teacher_forced_features, teacher_keyframes

DATA_VERSION = 1
RENDER_BATCH = 8


@dataclass(frozen=True)
class SequenceData:
    """One simulated sequence as flat arrays (what the cache file holds).

    Shape: t_ns ``(N,)``; obs_bounds ``(N + 1,)`` rows of frame i are ``obs_bounds[i]:obs_bounds[i + 1]``; ids
    ``(M,)``, uv ``(M, 2)``; positions_xyz, normals_xyz ``(L, 3)`` indexed by id; T_world_cam ``(N, 4, 4)``;
    imu_t_ns ``(S,)``, gyro ``(S, 3)``, accel ``(S, 3)``, imu_bounds ``(N + 1,)``.
    """

    name: str
    image_size: tuple[int, int]
    t_ns: np.ndarray
    obs_bounds: np.ndarray
    ids: np.ndarray
    uv: np.ndarray
    positions_xyz: np.ndarray
    normals_xyz: np.ndarray
    T_world_cam: np.ndarray
    imu_t_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    imu_bounds: np.ndarray

    def observations(self) -> list[FrameObservation]:
        """What the oracle front end would hand a selector, frame by frame."""
        out = []
        for i in range(len(self.t_ns)):
            rows = slice(self.obs_bounds[i], self.obs_bounds[i + 1])
            samples = slice(self.imu_bounds[i], self.imu_bounds[i + 1])
            ids = self.ids[rows]
            out.append(FrameObservation(
                index=i, t_ns=int(self.t_ns[i]), image_size=self.image_size, point_ids=ids, uv=self.uv[rows],
                positions_xyz=self.positions_xyz[ids], normals_xyz=self.normals_xyz[ids],
                T_world_cam=self.T_world_cam[i],
                imu=ImuSamples(self.imu_t_ns[samples], self.gyro[samples], self.accel[samples])))
        return out

    def save(self, path: Path) -> None:
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                  if f.name not in ("name", "image_size")}
        meta = json.dumps({"name": self.name, "image_size": list(self.image_size), "version": DATA_VERSION})

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: numpy would append .npz to a temporary name
                np.savez_compressed(f, meta=np.array(meta), **arrays)

        write_atomic(path, write)

    @staticmethod
    def load(path: Path) -> "SequenceData":
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
        return SequenceData(name=meta["name"], image_size=tuple(meta["image_size"]), **arrays)


def _low_resolution(camera: Camera, scale: int) -> Camera:
    """The pinhole whose pixel (u', v') covers full-resolution pixels around ``(s u' + (s - 1) / 2, ...)``."""
    return Camera(math.ceil(camera.width / scale), math.ceil(camera.height / scale), camera.fx / scale,
                  camera.fy / scale, (camera.cx + 0.5) / scale - 0.5, (camera.cy + 0.5) / scale - 0.5,
                  T_body_cam=camera.T_body_cam, rate_hz=camera.rate_hz)


def simulate_sequence(name: str, synth: SynthConfig, depth_scale: int = DataConfig.depth_scale,
                      config_path: str | Path | None = None) -> SequenceData:
    """The oracle's view of the world of ``synth`` without rendering images (module docstring)."""
    world = build_world(synth, config_path)
    rng_landmarks, _, rng_imu = (np.random.default_rng(s) for s in np.random.SeedSequence([synth.seed, 1]).spawn(3))
    landmarks = sample_landmarks(world.scene, synth.scene.landmarks_per_m2, synth.scene.max_landmarks, rng_landmarks)
    cam = world.cam0
    low = _low_resolution(cam, depth_scale)
    renderer = Renderer(world.scene, low, RenderConfig(shading=False, noise_std=0.0), color=False)
    T_world_cam = world.trajectory.pose(world.frame_t_ns) @ cam.T_body_cam
    ids, uv, bounds = [], [], [0]
    for start in range(0, len(T_world_cam), RENDER_BATCH):
        out = renderer.render(T_world_cam[start:start + RENDER_BATCH])
        for k in range(out.depth.shape[0]):
            index, uv_low, _ = visible_landmarks(landmarks, T_world_cam[start + k], low, out.depth[k],
                                                 quad_index_map=out.quad_index[k])
            uv_full = (uv_low + 0.5) * depth_scale - 0.5
            inside = np.all((uv_full >= -0.5) & (uv_full < np.array([cam.width, cam.height]) - 0.5), axis=1)
            ids.append(landmarks.ids[index[inside]])
            uv.append(uv_full[inside])
            bounds.append(bounds[-1] + int(inside.sum()))
    t0, t1 = int(world.frame_t_ns[0]), int(world.frame_t_ns[-1])
    if synth.imu.enabled:
        imu, _ = synthesize_imu(world.trajectory, np.eye(4), synth.imu.rate_hz, synth.imu, rng_imu, start_ns=t0,
                                end_ns=t1)
    else:
        imu = ImuSamples.empty()
    imu_bounds = np.concatenate([[0], np.searchsorted(imu.t_ns, world.frame_t_ns, side="right")])
    return SequenceData(name, (cam.width, cam.height), world.frame_t_ns.astype(np.int64),
                        np.asarray(bounds, np.int64), np.concatenate(ids).astype(np.int64), np.concatenate(uv),
                        landmarks.positions_xyz, landmarks.normals_xyz, T_world_cam, imu.t_ns,
                        np.asarray(imu.gyro_rad_s, float), np.asarray(imu.accel_m_s2, float),
                        imu_bounds.astype(np.int64))


def sequence_configs(sequence_set: SequenceSet) -> list[tuple[str, SynthConfig, Path]]:
    """``(name, synth config, config path)`` of every sequence of a set: seeds x EuRoC windows."""
    path = resolve_data_path(sequence_set.synth, None)
    base = load_config(SynthConfig, path)
    if sequence_set.frames is not None:
        base = dataclasses.replace(base, frames=sequence_set.frames)
    out = []
    for seed in sequence_set.seeds:
        windows = sequence_set.start_s if base.trajectory == "euroc" and sequence_set.start_s else (None,)
        for start_s in windows:
            synth = dataclasses.replace(base, seed=seed)
            tag = f"{path.stem}-s{seed}"
            if start_s is not None:
                duration = sequence_set.duration_s or base.euroc.duration_s
                synth = dataclasses.replace(synth, euroc=dataclasses.replace(base.euroc, start_s=start_s,
                                                                             duration_s=duration))
                tag += f"-t{start_s:g}"
            out.append((tag, synth, path))
    return out


def load_or_simulate(name: str, synth: SynthConfig, config_path: Path, depth_scale: int, cache_dir: str | Path
                     ) -> SequenceData:
    """The cached sequence, simulated and stored first when missing."""
    key = config_hash({"synth": to_dict(synth), "depth_scale": depth_scale, "version": DATA_VERSION})
    cache = Path(cache_dir) / f"{name}-{key}.npz"
    if cache.is_file():
        return SequenceData.load(cache)
    sequence = simulate_sequence(name, synth, depth_scale, config_path)
    cache.parent.mkdir(parents=True, exist_ok=True)
    sequence.save(cache)
    return sequence


@dataclass
class LabelledSequence:
    """A sequence with the teacher's key-frames (``(N,)`` bool) and reasons, and the features against them
    (``(N, F)``)."""

    name: str
    observations: list[FrameObservation]
    teacher: np.ndarray
    reasons: list
    features: np.ndarray


def segment_examples(features: np.ndarray, labels: np.ndarray, keyframes: np.ndarray
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
    """One ``(features (L, F), labels (L,))`` example per segment of ``keyframes`` (see :mod:`training.labels`)."""
    return [(features[s], labels[s].astype(np.float32)) for s in segments(keyframes)]


class SegmentDataset(Dataset):
    def __init__(self, examples: list[tuple[np.ndarray, np.ndarray]]):
        self.examples = examples

    def __len__(self) -> int:
        return len(self.examples)

    def __getitem__(self, index: int):
        return self.examples[index]


class LengthBuckets(Sampler):
    """Batches of segments of similar length, in a seeded random order: the segments are shuffled, cut into pools
    of ``pool`` batches, each pool sorted by length and cut into batches, and the batches shuffled. Padding (and
    the GRU's work on it) then stays small although segment lengths range from 1 to hundreds of frames."""

    def __init__(self, lengths: list[int], batch_size: int, generator: torch.Generator, pool: int = 16):
        self.lengths = np.asarray(lengths)
        self.batch_size = batch_size
        self.generator = generator
        self.pool = pool

    def __iter__(self):
        order = torch.randperm(len(self.lengths), generator=self.generator).numpy()
        batches = []
        step = self.batch_size * self.pool
        for start in range(0, len(order), step):
            chunk = order[start:start + step]
            chunk = chunk[np.argsort(self.lengths[chunk], kind="stable")]
            batches.extend(chunk[i:i + self.batch_size].tolist() for i in range(0, len(chunk), self.batch_size))
        for b in torch.randperm(len(batches), generator=self.generator).tolist():
            yield batches[b]

    def __len__(self) -> int:
        step = self.batch_size * self.pool
        full, rest = divmod(len(self.lengths), step)
        return full * self.pool + math.ceil(rest / self.batch_size)


def pad_segments(batch) -> dict[str, torch.Tensor]:
    """Pad a list of segments: features ``(B, T, F)``, labels ``(B, T)``, mask ``(B, T)`` bool."""
    length = max(len(labels) for _, labels in batch)
    num_features = batch[0][0].shape[1]
    features = torch.zeros(len(batch), length, num_features)
    labels = torch.zeros(len(batch), length)
    mask = torch.zeros(len(batch), length, dtype=torch.bool)
    for b, (x, y) in enumerate(batch):
        features[b, :len(y)] = torch.from_numpy(x)
        labels[b, :len(y)] = torch.from_numpy(y)
        mask[b, :len(y)] = True
    return {"features": features, "labels": labels, "mask": mask}


class PolicyDataModule(L.LightningDataModule):
    """Train / val / test sequences, the behaviour-cloning segments and the DAgger aggregate.

    After :meth:`setup`: ``sequences[split]`` (:class:`LabelledSequence` lists), ``train_examples`` (segments;
    :meth:`add_examples` appends DAgger segments), ``mean`` and ``std`` (``(F,)``, over the teacher-forced
    training frames) and ``positive_share`` (of those frames).
    """

    def __init__(self, config: TrainConfig, progress: bool = False):
        super().__init__()
        self.config = config
        self.progress = progress
        self.sequences: dict[str, list[LabelledSequence]] = {}
        self.train_examples: list[tuple[np.ndarray, np.ndarray]] = []
        self.val_examples: list[tuple[np.ndarray, np.ndarray]] = []
        self._loads = 0

    def prepare_data(self) -> None:
        """Simulate and cache every missing sequence."""
        for split in ("train", "val", "test"):
            self._load(split)

    def _load(self, split: str) -> list[SequenceData]:
        data = self.config.data
        specs = [spec for sequence_set in getattr(data, split) for spec in sequence_configs(sequence_set)]
        scale = data.test_depth_scale if split == "test" else data.depth_scale
        bar = tqdm(specs, desc=f"{split} sequences", unit="seq", disable=not self.progress)
        return [load_or_simulate(name, synth, path, scale, data.cache_dir) for name, synth, path in bar]

    def setup(self, stage: str | None = None) -> None:
        if self.sequences:
            return
        for split in ("train", "val", "test"):
            labelled = []
            for data in self._load(split):
                observations = data.observations()
                teacher, reasons = teacher_keyframes(observations, self.config.teacher)
                labelled.append(LabelledSequence(data.name, observations, teacher, reasons,
                                                 teacher_forced_features(observations, teacher)))
            self.sequences[split] = labelled
        train = self.sequences["train"]
        frames = np.concatenate([s.features[1:] for s in train])
        self.mean = frames.mean(axis=0)
        self.std = frames.std(axis=0)
        self.positive_share = float(np.mean(np.concatenate([s.teacher[1:] for s in train])))
        self.train_examples = [e for s in train for e in segment_examples(s.features, s.teacher, s.teacher)]
        self.val_examples = [e for s in self.sequences["val"] for e in segment_examples(s.features, s.teacher,
                                                                                        s.teacher)]

    def add_examples(self, examples: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Aggregate DAgger segments into the training set (the next epoch's loader sees them)."""
        self.train_examples.extend(examples)

    def train_dataloader(self) -> DataLoader:
        self._loads += 1  # reloaded every epoch: a new, seeded order each time
        generator = torch.Generator().manual_seed(self.config.seed * 100_003 + self._loads)
        sampler = LengthBuckets([len(y) for _, y in self.train_examples], self.config.data.batch_size, generator)
        return DataLoader(SegmentDataset(self.train_examples), batch_sampler=sampler, collate_fn=pad_segments)

    def val_dataloader(self) -> DataLoader:
        order = np.argsort([len(y) for _, y in self.val_examples], kind="stable")  # similar lengths together
        size = self.config.data.batch_size
        batches = [order[i:i + size].tolist() for i in range(0, len(order), size)]
        return DataLoader(SegmentDataset(self.val_examples), batch_sampler=batches, collate_fn=pad_segments)
