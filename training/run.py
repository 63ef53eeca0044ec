"""Train the policy: :func:`train_command` (``keyshot train``, ``python -m training``) and :func:`train`.

Steps: build (or read from the cache) the labelled sequences; behaviour cloning on the teacher's segments; DAgger
rounds inside the same Lightning fit (:class:`DaggerCallback`); the held-out test sequences scored by rolling the
student out as the ``learned`` selector against the teacher (one-to-one key-frame matching within
``evaluation.tolerance`` frames, frame 0 left out).

Written to ``DIR`` (atomically: a temporary folder renamed at the end):

========================  ==============================================================================
``policy.pt``             the plain network's state dict, normalisation, feature names, version, config hash
``checkpoints/last.ckpt`` the Lightning checkpoint (embeds the same policy under ``"policy"``)
``logs/metrics.csv``      the CSVLogger log (``train/loss``, ``val/loss``, ``val/f1``, ``val/keyframe_f1``, ...)
``learning_curve.png``    losses and F1 per epoch
``metrics.json``          data sizes, DAgger rounds, test scores (per sequence, per kind, pooled)
``timing.json``           wall-clock seconds per step and per DAgger round (kept out of ``metrics.json``)
``parity_features.npz``   the features of one test roll-out (``export`` checks onnxruntime against torch on them)
``train_config.yaml``     the exact config
========================  ==============================================================================
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger

from keyshot_torch.config import apply_overrides, from_dict, load_yaml, save_config
from keyshot_torch.evaluation.selection import precision_recall_f1
from keyshot_torch.policy.model import KeyframePolicyNet
from keyshot_torch.policy.runtime import save_bundle
from keyshot_torch.files import check_output, staged_directory, write_timing

from .config import EvaluationConfig, TrainConfig, config_hash
from .datamodule import LabelledSequence, PolicyDataModule, segment_examples
from .labels import dagger_labels, keyframe_scores, rollout
from .module import PolicyModule


def load_train_config(config_path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """The config file (None: defaults) with ``overrides`` (dotted keys, e.g. ``{"dagger.rounds": 0}``) applied."""
    data = apply_overrides(load_yaml(config_path) if config_path is not None else {}, overrides or {})
    return from_dict(TrainConfig, data, where=str(config_path or "TrainConfig"))


def score_sequences(policy, sequences: list[LabelledSequence], threshold: float, tolerance: int
                    ) -> tuple[dict, list[np.ndarray]]:
    """Roll the student out on each sequence and score it against the teacher.

    Returns ``{"sequences": {name: scores}, "kinds": {kind: pooled}, "pooled": pooled}`` (a kind is the synth
    config's name) and the roll-out features per sequence. Pooled scores sum the matches and key-frame counts over
    sequences; ``count_error`` is ``keyframes / teacher_keyframes - 1``.
    """
    per_sequence, features = {}, []
    for sequence in sequences:
        x, keys, _ = rollout(policy, sequence.observations, threshold)
        per_sequence[sequence.name] = keyframe_scores(keys, sequence.teacher, tolerance)
        features.append(x)
    kinds: dict[str, list[dict]] = {}
    for name, scores in per_sequence.items():
        kinds.setdefault(name.split("-s")[0], []).append(scores)
    return {"sequences": per_sequence, "kinds": {k: _pooled(v) for k, v in kinds.items()},
            "pooled": _pooled(list(per_sequence.values()))}, features


def _pooled(scores: list[dict]) -> dict:
    matched = sum(s["matched"] for s in scores)
    predicted = sum(s["keyframes"] for s in scores)
    true = sum(s["teacher_keyframes"] for s in scores)
    precision, recall, f1 = precision_recall_f1(matched, predicted, true)
    return {"f1": f1, "precision": precision, "recall": recall, "keyframes": predicted, "teacher_keyframes": true,
            "count_error": predicted / true - 1 if true else 0.0, "sequences": len(scores)}


class DaggerCallback(L.Callback):
    """At the end of epoch ``dagger.first_epoch`` and every ``dagger.every_epochs`` after it: score a roll-out on the
    validation sequences (``val/keyframe_f1``, ``val/count_error``) and, for the first ``dagger.rounds`` of these,
    roll the student out on the training sequences, relabel with the teacher (:func:`dagger_labels`) and add the
    segments to the training set."""

    def __init__(self, datamodule: PolicyDataModule, config: TrainConfig):
        self.datamodule = datamodule
        self.config = config
        self.rounds_done = 0
        self.history: list[dict] = []
        self.seconds: list[float] = []  # per entry of ``history``

    def on_train_epoch_end(self, trainer: L.Trainer, module: PolicyModule) -> None:
        d, epoch = self.config.dagger, trainer.current_epoch + 1
        if epoch < d.first_epoch or (epoch - d.first_epoch) % d.every_epochs:
            return
        started = time.perf_counter()
        policy = module.policy()
        entry = {"epoch": epoch}
        if self.datamodule.sequences["val"]:
            scores, _ = score_sequences(policy, self.datamodule.sequences["val"], d.threshold,
                                        self.config.evaluation.tolerance)
            entry.update(val_keyframe_f1=scores["pooled"]["f1"], val_count_error=scores["pooled"]["count_error"])
            module.log_dict({"val/keyframe_f1": entry["val_keyframe_f1"],
                             "val/count_error": entry["val_count_error"]})
        if self.rounds_done < d.rounds:
            added = 0
            for sequence in self.datamodule.sequences["train"]:
                features, keys, _ = rollout(policy, sequence.observations, d.threshold)
                labels = dagger_labels(sequence.observations, keys, self.config.teacher)
                examples = segment_examples(features, labels, keys)
                self.datamodule.add_examples(examples)
                added += len(examples)
            self.rounds_done += 1
            entry.update(dagger_round=self.rounds_done, added_segments=added)
        self.history.append(entry)
        self.seconds.append(time.perf_counter() - started)


def plot_learning_curve(metrics_csv: Path, out_png: Path, tolerance: int = EvaluationConfig.tolerance) -> None:
    """Losses (left axis) and F1 scores (right axis) per epoch from the CSVLogger file; ``tolerance`` (frames) is the
    roll-out scores'."""
    import csv

    from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib only when a curve is drawn
    from matplotlib.figure import Figure

    rows = list(csv.DictReader(metrics_csv.open()))

    def series(key: str) -> tuple[list[float], list[float]]:
        points = [(float(r["epoch"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
        return [p[0] + 1 for p in points], [p[1] for p in points]

    figure = Figure(figsize=(7, 4))
    FigureCanvasAgg(figure)
    ax = figure.add_subplot(1, 1, 1)
    for key, style in (("train/loss_epoch", "-"), ("val/loss", "--")):
        ax.plot(*series(key), style, label=key)
    ax.set_xlabel("epoch")
    ax.set_ylabel("weighted BCE")
    right = ax.twinx()
    for key, style, label in (("val/f1", "g:", "val/f1 (per frame, teacher's key-frames)"),
                              ("val/keyframe_f1", "go-", f"val/keyframe_f1 (roll-out, {tolerance}-frame tolerance)")):
        right.plot(*series(key), style, label=label)
    right.set_ylabel("F1")
    right.set_ylim(0, 1.02)
    lines = ax.get_legend_handles_labels()
    more = right.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], loc="center right", fontsize=8)
    ax.set_title("key-frame policy training")
    figure.tight_layout()
    figure.savefig(out_png, dpi=100)


def train(config: TrainConfig, out_dir: Path, progress: bool = True) -> dict:
    """Train into ``out_dir`` (which must not exist yet: the caller stages it); returns the metrics."""
    started = time.perf_counter()
    L.seed_everything(config.seed, workers=True, verbose=False)
    torch.set_num_threads(config.threads)
    digest = config_hash(config)
    datamodule = PolicyDataModule(config, progress=progress)
    datamodule.prepare_data()
    data_seconds = time.perf_counter() - started
    datamodule.setup("fit")
    labels_seconds = time.perf_counter() - started - data_seconds
    share = datamodule.positive_share
    pos_weight = config.optim.pos_weight
    if pos_weight is None:
        pos_weight = ((1 - share) / share) ** config.optim.pos_weight_power if share > 0 else 1.0
    model = KeyframePolicyNet(hidden_size=config.model.hidden_size, head_size=config.model.head_size)
    module = PolicyModule(model, datamodule.mean, datamodule.std, pos_weight, config.optim.lr,
                          config.optim.weight_decay, config.evaluation.threshold, digest)
    dagger = DaggerCallback(datamodule, config)
    logger = CSVLogger(str(out_dir), name="logs", version="")
    t = config.trainer
    trainer = L.Trainer(accelerator=t.accelerator, devices=t.devices, strategy=t.strategy, precision=t.precision,
                        max_epochs=t.max_epochs, log_every_n_steps=t.log_every_n_steps,
                        gradient_clip_val=t.gradient_clip_val, deterministic=t.deterministic, logger=logger,
                        callbacks=[dagger, ModelCheckpoint(dirpath=out_dir / "checkpoints", save_last=True,
                                                           save_top_k=0)],
                        reload_dataloaders_every_n_epochs=1, enable_progress_bar=progress,
                        enable_model_summary=False, num_sanity_val_steps=0)
    fit_started = time.perf_counter()
    trainer.fit(module, datamodule=datamodule)
    fit_seconds = time.perf_counter() - fit_started

    save_bundle(module.bundle(), out_dir / "policy.pt")
    evaluation = config.evaluation
    test, features = score_sequences(module.policy(), datamodule.sequences["test"], evaluation.threshold,
                                     evaluation.tolerance)
    if features:
        np.savez_compressed(out_dir / "parity_features.npz", features=features[0],
                            sequence=np.array(datamodule.sequences["test"][0].name))
    plot_learning_curve(Path(logger.log_dir) / "metrics.csv", out_dir / "learning_curve.png", evaluation.tolerance)
    save_config(config, out_dir / "train_config.yaml")
    metrics = {
        "config_hash": digest,
        "data": {split: {"sequences": len(seqs), "frames": int(sum(len(s.observations) for s in seqs)),
                         "teacher_keyframes": int(sum(s.teacher[1:].sum() for s in seqs)),
                         "teacher_reasons": _reasons(seqs)}
                 for split, seqs in datamodule.sequences.items()},
        "positive_share": share, "pos_weight": pos_weight,
        "train_segments": len(datamodule.train_examples), "dagger": dagger.history,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "test": test,
    }
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    write_timing(out_dir, {"seconds": {"data": data_seconds, "labels_features": labels_seconds, "fit": fit_seconds,
                                       "total": time.perf_counter() - started},
                           "dagger_seconds": dagger.seconds})
    return metrics


def _reasons(sequences: list[LabelledSequence]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for s in sequences:
        for reason in s.reasons[1:]:
            if reason is not None:
                counts[reason] = counts.get(reason, 0) + 1
    return counts


def train_command(config_path: str | Path | None, out_dir: str | Path, progress: bool = True,
                  overrides: dict | None = None) -> dict:
    """``keyshot train``: train with the config file into ``out_dir`` (replaced if it exists), atomically.

    Returns the metrics (also written to ``out_dir/metrics.json``; the timings are in ``out_dir/timing.json``).
    """
    config = load_train_config(config_path, overrides)
    inputs = train_inputs(config, config_path)
    check_output(out_dir, inputs, kind="folder")
    with staged_directory(out_dir, inputs=inputs) as staging:
        return train(config, staging, progress)


def train_inputs(config: TrainConfig, config_path: str | Path | None) -> list[Path]:
    """The files training reads: the config file and the synth configs of its sequence sets."""
    from keyshot_torch.synth.generate import resolve_data_path

    sets = [s for split in (config.data.train, config.data.val, config.data.test) for s in split]
    return [Path(p) for p in ([config_path] if config_path is not None else [])] + \
        sorted({resolve_data_path(s.synth, None) for s in sets})

