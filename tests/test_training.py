"""Policy training: cheap sequences equal the oracle's, labels and DAgger relabelling, a Lightning fast_dev_run,
and a tiny train -> export -> onnxruntime round trip with torch parity on a whole sequence."""
from __future__ import annotations

import csv
import dataclasses
import json

import lightning as L
import numpy as np
import pytest
import torch

from keyshot_torch.config import load_config
from keyshot_torch.errors import InputError
from keyshot_torch.policy.features import FEATURE_NAMES
from keyshot_torch.policy.model import KeyframePolicyNet
from keyshot_torch.policy.runtime import OnnxPolicy, PolicyBundle, TorchPolicy, read_bundle, save_bundle
from keyshot_torch.selectors import run_selector
from keyshot_torch.selectors.geometric import GeometricConfig
from keyshot_torch.selectors.learned import LearnedConfig, LearnedSelector
from keyshot_torch.synth.config import SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.synth.world import SyntheticSequence
from keyshot_torch.tracking.oracle import oracle_observations
from training.config import DataConfig, SequenceSet, TrainConfig
from training.datamodule import PolicyDataModule, load_or_simulate, simulate_sequence
from training.labels import dagger_labels, keyframe_scores, segments, teacher_keyframes
from training.module import PolicyModule
from training.run import load_train_config, train_command

TINY_SYNTH = """\
trajectory: handheld
seed: 0
rig: {width: 160, height: 120, fx: 125.0, fy: 125.0, cx: 79.5, cy: 59.5, fps: 10.0, color: false}
scene: {texture_px: 32, landmarks_per_m2: 15.0}
"""


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    path = tmp_path_factory.mktemp("synth") / "tiny.yaml"
    path.write_text(TINY_SYNTH)
    return path


@pytest.fixture(scope="module")
def tiny_sequence(tiny_synth):
    return simulate_sequence("tiny", load_config(SynthConfig, tiny_synth, frames=80, seed=3), depth_scale=4)


def tiny_train_config(synth_path, cache_dir, **changes) -> TrainConfig:
    data = DataConfig(train=(SequenceSet(synth=str(synth_path), seeds=(1, 2), frames=60),),
                      val=(SequenceSet(synth=str(synth_path), seeds=(5,), frames=40),),
                      test=(SequenceSet(synth=str(synth_path), seeds=(9,), frames=60),),
                      depth_scale=4, test_depth_scale=4, cache_dir=str(cache_dir), batch_size=8)
    return dataclasses.replace(TrainConfig(data=data, threads=1), **changes)


def test_segments_are_the_frames_after_each_keyframe_up_to_the_next():
    keys = np.array([1, 0, 0, 1, 0, 1, 0, 0], dtype=bool)
    assert segments(keys) == [slice(1, 4), slice(4, 6), slice(6, 8)]
    assert segments(np.array([1, 0, 1], dtype=bool)) == [slice(1, 3)]
    assert segments(np.array([1], dtype=bool)) == []


def test_simulated_sequence_equals_the_oracle_of_the_generated_world(tiny_synth, tmp_path):
    config = load_config(SynthConfig, tiny_synth, frames=4)
    generate_world(config, tmp_path / "world", progress=False)
    oracle = list(oracle_observations(SyntheticSequence(tmp_path / "world")))
    cheap = simulate_sequence("tiny", config, depth_scale=1).observations()
    assert len(cheap) == len(oracle) == 4
    for a, b in zip(cheap, oracle):
        assert np.array_equal(a.point_ids, b.point_ids) and len(a.point_ids) > 50
        assert np.allclose(a.uv, b.uv, atol=1e-9)
        assert np.allclose(a.positions_xyz, b.positions_xyz, atol=1e-8)  # landmarks.csv keeps 9 decimals
        assert np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
        assert np.array_equal(a.imu.t_ns, b.imu.t_ns) and np.allclose(a.imu.accel_m_s2, b.imu.accel_m_s2)


def test_sequences_are_cached_by_config_hash(tiny_synth, tmp_path):
    config = load_config(SynthConfig, tiny_synth, frames=5)
    first = load_or_simulate("tiny", config, tiny_synth, 4, tmp_path)
    files = sorted(tmp_path.glob("tiny-*.npz"))
    again = load_or_simulate("tiny", config, tiny_synth, 4, tmp_path)
    assert len(files) == 1 and np.array_equal(first.ids, again.ids) and again.image_size == (160, 120)
    load_or_simulate("tiny", dataclasses.replace(config, seed=1), tiny_synth, 4, tmp_path)
    assert len(list(tmp_path.glob("tiny-*.npz"))) == 2


def test_dagger_relabelling_answers_for_the_students_keyframes(tiny_sequence):
    observations = tiny_sequence.observations()
    visual = GeometricConfig(imu=False)
    teacher, _ = teacher_keyframes(observations, visual)
    assert teacher[1:].sum() >= 2
    # the student took the teacher's key-frames: the teacher's own labels come back
    assert np.array_equal(dagger_labels(observations, teacher, visual), teacher.astype(np.float32))
    # a student that never fires after frame 0: "not yet" until the teacher's first key-frame, then "now"
    never = np.zeros(len(observations), dtype=bool)
    never[0] = True
    labels = dagger_labels(observations, never, visual)
    first = int(np.flatnonzero(teacher[1:])[0]) + 1
    assert not labels[1:first].any() and labels[first:].all()
    # with the IMU trigger on, the relabelling of the teacher's own key-frames still agrees almost everywhere
    full = GeometricConfig()
    teacher, _ = teacher_keyframes(observations, full)
    assert np.mean(dagger_labels(observations, teacher, full) == teacher) > 0.95


def test_keyframe_scores_match_within_the_tolerance_one_to_one():
    teacher = np.zeros(30, dtype=bool)
    teacher[[0, 10, 20]] = True
    student = np.zeros(30, dtype=bool)
    student[[0, 12, 13, 27]] = True
    scores = keyframe_scores(student, teacher, tolerance=2)
    assert scores["matched"] == 1 and scores["keyframes"] == 3 and scores["teacher_keyframes"] == 2
    assert scores["f1"] == pytest.approx(2 * (1 / 3) * (1 / 2) / (1 / 3 + 1 / 2))


@pytest.mark.slow
def test_lightning_fast_dev_run(tiny_synth, tmp_path):
    config = tiny_train_config(tiny_synth, tmp_path / "cache")
    datamodule = PolicyDataModule(config)
    datamodule.prepare_data()
    datamodule.setup("fit")
    assert datamodule.train_examples and datamodule.mean.shape == (len(FEATURE_NAMES),)
    module = PolicyModule(KeyframePolicyNet(), datamodule.mean, datamodule.std, pos_weight=3.0)
    trainer = L.Trainer(fast_dev_run=True, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False)
    trainer.fit(module, datamodule=datamodule)
    assert np.isfinite(float(trainer.callback_metrics["train/loss"]))
    assert {"val/loss", "val/f1"} <= set(trainer.callback_metrics)


@pytest.mark.slow
def test_train_export_round_trip_with_onnxruntime_parity(tiny_synth, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))  # onnxruntime's cache
    config_path = tmp_path / "train.yaml"
    config_path.write_text(f"""\
threads: 1
data:
  train: [{{synth: {tiny_synth}, seeds: [1, 2], frames: 60}}]
  val: [{{synth: {tiny_synth}, seeds: [5], frames: 40}}]
  test: [{{synth: {tiny_synth}, seeds: [9], frames: 60}}]
  depth_scale: 4
  test_depth_scale: 4
  cache_dir: {tmp_path / 'cache'}
  batch_size: 8
dagger: {{rounds: 1, first_epoch: 1, every_epochs: 1}}
trainer: {{max_epochs: 3, log_every_n_steps: 1}}
""")
    out = tmp_path / "run"
    metrics = train_command(config_path, out, progress=False)
    for name in ("policy.pt", "checkpoints/last.ckpt", "logs/metrics.csv", "learning_curve.png", "metrics.json",
                 "parity_features.npz", "train_config.yaml", "timing.json"):
        assert (out / name).is_file(), name
    assert "seconds" not in (out / "metrics.json").read_text()  # timings only in timing.json
    timing = json.loads((out / "timing.json").read_text())
    assert timing["seconds"]["total"] >= timing["seconds"]["fit"] > 0 and len(timing["dagger_seconds"]) == 3
    assert metrics["dagger"][0]["dagger_round"] == 1 and metrics["dagger"][0]["added_segments"] > 0
    assert json.loads((out / "metrics.json").read_text())["config_hash"] == metrics["config_hash"]
    columns = next(csv.reader((out / "logs/metrics.csv").open()))
    assert {"train/loss_step", "val/loss", "val/f1", "val/keyframe_f1"} <= set(columns)
    # the checkpoint embeds the same plain model as policy.pt
    a, b = read_bundle(out / "policy.pt"), read_bundle(out / "checkpoints/last.ckpt")
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)

    from export.onnx import export_policy

    onnx_path = export_policy(out / "policy.pt", tmp_path / "policy.onnx")  # the default (lean) exporter
    onnx_policy = OnnxPolicy(onnx_path)
    assert onnx_policy.config_hash == metrics["config_hash"] and onnx_policy.state_size == 32

    observations = simulate_sequence("tiny", load_config(SynthConfig, tiny_synth, frames=80, seed=11),
                                     depth_scale=4).observations()
    torch_policy = TorchPolicy(read_bundle(out / "policy.pt").build())
    _, stats = run_selector(LearnedSelector(policy=torch_policy), observations)
    # a threshold inside the probabilities' range, so that both runtimes take several key-frames
    threshold = float(np.quantile([s["probability"] for s in stats], 0.8))
    runs = {}
    for name, policy in (("torch", torch_policy), ("onnx", onnx_policy)):
        runs[name] = run_selector(LearnedSelector(LearnedConfig(threshold=threshold), policy=policy), observations)
    keys = {name: [d.index for d in decisions if d.is_keyframe] for name, (decisions, _) in runs.items()}
    assert keys["torch"] == keys["onnx"] and len(keys["torch"]) >= 3
    p_torch = np.array([s["probability"] for s in runs["torch"][1]])
    p_onnx = np.array([s["probability"] for s in runs["onnx"][1]])
    assert np.abs(p_torch - p_onnx).max() <= 1e-5


def test_config_overrides_and_unknown_keys(tmp_path):
    config = load_train_config(None, {"dagger.rounds": 0, "teacher.imu": False})
    assert config.dagger.rounds == 0 and config.teacher.imu is False
    bad = tmp_path / "bad.yaml"
    bad.write_text("dagger: {roundz: 2}\n")
    with pytest.raises(InputError, match="roundz"):
        load_train_config(bad)


def test_export_rejects_bad_input(tmp_path):
    from export.onnx import export_policy

    with pytest.raises(InputError, match="not found"):
        export_policy(tmp_path / "none.pt", tmp_path / "policy.onnx")
    model = KeyframePolicyNet()
    bundle = PolicyBundle.from_model(model, np.zeros(len(FEATURE_NAMES)), np.ones(len(FEATURE_NAMES)), "x")
    save_bundle(bundle, tmp_path / "policy.pt")
    with pytest.raises(InputError, match=r"\.onnx"):
        export_policy(tmp_path / "policy.pt", tmp_path / "policy.bin")
    data = bundle.to_dict()
    data["feature_names"] = ["only_one"]
    torch.save(data, tmp_path / "old.pt")
    with pytest.raises(InputError, match="other features"):
        export_policy(tmp_path / "old.pt", tmp_path / "policy.onnx")
    assert not list(tmp_path.glob("*.onnx"))


def test_a_failed_cache_write_leaves_no_temporary(tiny_synth, tmp_path, monkeypatch):
    import training.datamodule as datamodule

    sequence = simulate_sequence("tiny", load_config(SynthConfig, tiny_synth, frames=3), depth_scale=4)

    def full_disk(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(datamodule.np, "savez_compressed", full_disk)
    with pytest.raises(OSError, match="disk full"):
        sequence.save(tmp_path / "tiny.npz")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("override, message", [
    ({"trainer.max_epochs": -1}, "trainer: .* out of range: max_epochs"),
    ({"trainer.max_epochs": 0}, "out of range: max_epochs"),
    ({"trainer.devices": 0}, "out of range: devices"),
    ({"trainer.gradient_clip_val": -1.0}, "out of range: gradient_clip_val"),
    ({"optim.lr": 0.0}, "optim: expected lr > 0"),
    ({"optim.lr": float("inf")}, "optim.lr: expected a finite number"),
    ({"model.hidden_size": 0}, "model: expected hidden_size"),
    ({"dagger.threshold": 1.0}, "dagger.threshold: expected a probability threshold strictly between 0 and 1"),
    ({"evaluation.threshold": float("nan")}, "evaluation.threshold: expected a finite number"),
    ({"evaluation.tolerance": -1}, "evaluation.tolerance"),
    ({"threads": 0}, "threads: expected >= 1"),
    ({"seed": -1}, "seed: expected a seed"),
    ({"data.train": [{"seeds": []}]}, "seeds: expected a non-empty list of distinct seeds"),
    ({"data.train": [{"seeds": [1, 1]}]}, "seeds: expected a non-empty list of distinct seeds"),
    ({"data.train": [{"frames": 1}]}, "frames: expected at least 2 frames"),
    ({"data.train": [{"duration_s": 0.0}]}, "duration_s: expected a duration > 0"),
])
def test_training_configs_that_would_never_end_or_make_no_sense_are_refused(override, message):
    with pytest.raises(InputError, match=message):
        load_train_config(None, override)


def test_train_cli_refuses_endless_training_in_one_line(tmp_path, capsys):
    from keyshot_torch.cli import main

    (tmp_path / "t.yaml").write_text("trainer: {max_epochs: -1}\n")
    assert main(["train", "--config", str(tmp_path / "t.yaml"), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "max_epochs" in err[0] and not (tmp_path / "run").exists()


@pytest.mark.parametrize("threshold", ["nan", "2", "1", "0", "-0.5", "inf"])
def test_export_refuses_a_threshold_that_never_or_always_fires(tmp_path, capsys, threshold):
    from keyshot_torch.cli import main

    bundle = PolicyBundle.from_model(KeyframePolicyNet(), np.zeros(len(FEATURE_NAMES)), np.ones(len(FEATURE_NAMES)),
                                     "x")
    save_bundle(bundle, tmp_path / "policy.pt")
    code = main(["export", str(tmp_path / "policy.pt"), "--out", str(tmp_path / "p.onnx"), "--threshold", threshold])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "threshold strictly between 0 and 1" in err[0], err
    assert not list(tmp_path.glob("*.onnx"))
    with pytest.raises(InputError, match="LearnedConfig.threshold"):
        LearnedConfig(threshold=float(threshold))
