"""The capture session and ``keyshot capture``: events on a small synthetic world, JSON lines, the learned
key-frames against the learned selector alone, disagreements exactly where two selectors differ, tracking loss,
sources that end mid-stream, and policy files that fail at load.

Nothing is trained: the policies are hand-set or random networks exported with the project's own exporter."""
from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import shutil
import time

import cv2
import numpy as np
import pytest
import torch

from keyshot_torch.capture.session import CaptureSession, default_analytic
from keyshot_torch.commands.capture import capture_command
from keyshot_torch.config import load_config
from keyshot_torch.errors import FormatError, InputError, ShapeError
from keyshot_torch.policy.features import FEATURE_NAMES, POLICY_VERSION
from keyshot_torch.policy.model import KeyframePolicyNet, StreamingPolicy
from keyshot_torch.policy.runtime import OnnxPolicy, PolicyBundle, TorchPolicy, save_bundle
from keyshot_torch.selectors import run_selector
from keyshot_torch.selectors.interval import IntervalConfig, IntervalSelector
from keyshot_torch.selectors.learned import LearnedSelector
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.synth.config import SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.tracking.frontend import FrontEndConfig, stereo_observations
from keyshot_torch.types import ImuSamples

pytestmark = pytest.mark.slow  # end-to-end runs over whole sequences

F = len(FEATURE_NAMES)
FRAMES = 60
WORLD = """\
trajectory: handheld
seed: 0
rig: {stereo: true, width: 160, height: 120, fx: 125.0, fy: 125.0, cx: 79.5, cy: 59.5, fps: 10.0, color: false}
scene: {texture_px: 32, landmarks_per_m2: 15.0}
"""


@pytest.fixture(scope="module", autouse=True)
def home(tmp_path_factory):
    """onnxruntime writes a cache under ~ when imported: keep it in a temporary folder."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HOME", str(tmp_path_factory.mktemp("home")))
        yield


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 60-frame stereo-inertial hand-held world at 160 x 120, 10 fps, with ground truth."""
    folder = tmp_path_factory.mktemp("world")
    (folder / "world.yaml").write_text(WORLD)
    config = load_config(SynthConfig, folder / "world.yaml", frames=FRAMES, seed=3)
    generate_world(config, folder / "seq", progress=False)
    return folder / "seq"


@pytest.fixture(scope="module")
def observations(world):
    """What the capture replay's stereo front end sees (same settings, ground-truth poses)."""
    return list(stereo_observations(EurocSequence(world), FrontEndConfig(), poses="groundtruth"))


def export(policy: StreamingPolicy, folder, name: str) -> str:
    from export.onnx import export_policy

    bundle = PolicyBundle.from_model(policy.model, policy.mean.numpy(), policy.std.numpy(), name)
    path = save_bundle(bundle, folder / f"{name}.pt")
    features = np.zeros((20, F), np.float32)
    return str(export_policy(path, folder / f"{name}.onnx", features=features))


def periodic_policy(period: int) -> StreamingPolicy:
    """Key-frame probability ``sigmoid(2 * frames_since_key + 1 - 2 * period)``: a key-frame every ``period``
    frames whatever the images (zero GRU, one head unit reading ``frames_since_key``)."""
    model = KeyframePolicyNet()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.head[0].weight[0, FEATURE_NAMES.index("frames_since_key")] = 1.0
        model.head[2].weight[0, 0] = 2.0
        model.head[2].bias.fill_(1.0 - 2.0 * period)
    return StreamingPolicy(model, torch.zeros(F), torch.ones(F)).eval()


def periodic_probability(frames_since_key: int, period: int) -> float:
    return 1.0 / (1.0 + math.exp(-(2.0 * frames_since_key + 1.0 - 2.0 * period)))


@pytest.fixture(scope="module")
def policies(tmp_path_factory, observations):
    """``periodic``: a key-frame every 5 frames; ``random``: a seeded random network normalised to the world's
    features (taken with a key-frame every 5 frames), its output bias set so that it takes 4 to 20 key-frames."""
    folder = tmp_path_factory.mktemp("policies")
    periodic = LearnedSelector(policy=TorchPolicy(periodic_policy(5)))
    _, stats = run_selector(periodic, observations)
    features = np.array([[s[name] for name in FEATURE_NAMES] for s in stats], dtype=np.float32)
    torch.manual_seed(0)
    random_policy = StreamingPolicy(KeyframePolicyNet(), torch.from_numpy(features.mean(axis=0)),
                                    torch.from_numpy(features.std(axis=0) + 1e-3)).eval()
    bias = random_policy.model.head[2].bias
    for shift in np.linspace(-4.0, 4.0, 33):
        with torch.no_grad():
            bias.fill_(float(shift))
        decisions, _ = run_selector(LearnedSelector(policy=TorchPolicy(random_policy)), observations)
        if 4 <= sum(d.is_keyframe for d in decisions) <= 20:
            break
    return {"periodic": export(periodic_policy(5), folder, "periodic"),
            "random": export(random_policy, folder, "random")}


def parse_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def run_capture(*args, **kwargs) -> tuple[dict, list[dict]]:
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        summary = capture_command(*args, **kwargs)
    return summary, parse_lines(stdout.getvalue())


@pytest.fixture(scope="module")
def stereo_run(world, policies, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "events.jsonl"
    summary, events = run_capture(world, policies["random"], out=out)
    return summary, events, out


def keyframes(events: list[dict], selector: str) -> list[int]:
    return [e["frame"] for e in events if e["type"] == "keyframe" and e["selector"] == selector]


# ---------------------------------------------------------------------------------------------------------------


def test_replay_emits_json_lines_that_parse_and_match_the_out_file(stereo_run):
    summary, events, out = stereo_run
    assert all({"type", "frame", "t_ns"} <= set(e) for e in events)
    start, end = events[0], events[-1]
    assert start["type"] == "session_start" and start["front_end"] == "stereo" and start["imu"] is True
    assert start["analytic"] == default_analytic(stereo=True, poses=True) == "geometric"
    assert end == {"type": "session_end", "frame": FRAMES - 1, "t_ns": end["t_ns"], "reason": "end_of_stream",
                   "detail": "", "frames": FRAMES}
    assert parse_lines(out.read_text()) == events
    assert sorted(p.name for p in out.parent.iterdir()) == ["events.jsonl"]  # no staging file left
    assert summary["frames"] == FRAMES and summary["events"] == len(events)
    assert summary["keyframes_learned"] == len(keyframes(events, "learned"))
    assert summary["keyframes_analytic"] == len(keyframes(events, "geometric"))
    assert summary["keyshots"] == sum(e["type"] == "keyshot" for e in events) >= 1
    for component in ("source", "front_end", "learned", "analytic", "keyshot", "total"):
        assert 0 < summary[f"latency_{component}_median_ms"] <= summary[f"latency_{component}_p95_ms"] \
               <= summary[f"latency_{component}_max_ms"]
    assert all(isinstance(v, (str, int, float)) for v in summary.values())


def test_learned_keyframes_equal_the_learned_selector_run_alone(stereo_run, observations, policies):
    _, events, _ = stereo_run
    decisions, stats = run_selector(LearnedSelector(policy=OnnxPolicy(policies["random"])), observations)
    alone = [d.index for d in decisions if d.is_keyframe]
    assert len(alone) >= 3  # the random policy takes several key-frames, so the comparison means something
    assert keyframes(events, "learned") == alone
    probabilities = {e["frame"]: e["probability"] for e in events
                     if e["type"] == "keyframe" and e["selector"] == "learned"}
    assert probabilities == pytest.approx({k: stats[k]["probability"] for k in alone}, abs=1e-6)


def test_disagreements_where_the_policy_and_the_geometric_selector_differ(stereo_run):
    _, events, _ = stereo_run
    learned, geometric = set(keyframes(events, "learned")), set(keyframes(events, "geometric"))
    disagreements = {e["frame"]: e["fired"] for e in events if e["type"] == "disagreement"}
    assert disagreements == {**{k: "learned" for k in learned - geometric},
                             **{k: "geometric" for k in geometric - learned}}


def test_disagreement_records_exactly_where_two_selectors_differ(world, policies):
    period, every = 5, 7
    session = CaptureSession(OnnxPolicy(policies["periodic"]), IntervalSelector(IntervalConfig(every_frames=every)),
                             keyshots=False)
    events = []
    for frame in EurocSequence(world).frames():
        events += session.process(frame)
    events = [e.to_dict() for e in events + session.finish()]
    learned, interval = set(range(0, FRAMES, period)), set(range(0, FRAMES, every))
    assert keyframes(events, "learned") == sorted(learned)
    assert keyframes(events, "interval") == sorted(interval)
    records = {e["frame"]: e for e in events if e["type"] == "disagreement"}
    assert sorted(records) == sorted(learned ^ interval)
    for frame, record in records.items():
        fired = "learned" if frame in learned else "interval"
        assert record["fired"] == fired and record["reason"] == fired
        assert record["probability"] == pytest.approx(periodic_probability(frame % period or period, period),
                                                      abs=1e-5)
    assert session.counts["disagreements"] == len(records)
    assert session.counts["learned_only"] == len(learned - interval)
    # the session's step includes each component's time
    parts = np.sum([session.latency_ms[c] for c in ("front_end", "learned", "analytic")], axis=0)
    assert len(session.latency_ms["total"]) == FRAMES and np.all(np.asarray(session.latency_ms["total"]) >= parts)


def test_tracking_lost_on_blank_frames_and_regained(world, policies):
    session = CaptureSession(policies["periodic"], "interval", keyshots=False)
    events = []
    for frame in EurocSequence(world).cam0_frames(stop=32):
        if 20 <= frame.index < 25:
            frame = dataclasses.replace(frame, image=np.zeros_like(frame.image))
        events += session.process(frame)
    tracking = [(e.type, e.frame) for e in events if e.type.startswith("tracking")]
    # frame 25 is tracked afresh (new ids), so the track is back at 26
    assert tracking == [("tracking_lost", 20), ("tracking_regained", 26)]


def test_imu_given_apart_from_the_frames_is_the_same_input(world, policies):
    frames = list(EurocSequence(world).cam0_frames(stop=20))
    runs = []
    for separate in (False, True):
        session = CaptureSession(policies["random"], "interval", keyshots=False)
        probabilities = []
        for frame in frames:
            if separate:
                session.add_imu(frame.imu)
                frame = dataclasses.replace(frame, imu=ImuSamples.empty())
            session.process(frame)
            probabilities.append(session.learned.last_stats["probability"])
        runs.append(probabilities)
    assert runs[0] == runs[1]
    assert len(frames[5].imu) > 0


def test_mono_image_folder_replay_in_real_time(world, policies):
    started = time.perf_counter()
    summary, events = run_capture(world / "mav0" / "cam0" / "data", policies["periodic"], realtime=True,
                                  max_frames=6)
    elapsed = time.perf_counter() - started
    assert elapsed >= 0.5  # five 0.1 s frame intervals
    start = events[0]
    assert start["front_end"] == "mono" and start["analytic"] == "vins" and start["imu"] is False and start["note"]
    assert events[-1]["reason"] == "max_frames" and events[-1]["frames"] == 6
    assert summary["source_kind"] == "images" and summary["realtime"] == 1
    assert keyframes(events, "learned") == [0, 5]


def test_missing_image_mid_stream_ends_cleanly_with_events_flushed(world, policies, tmp_path):
    copy = tmp_path / "seq"
    shutil.copytree(world, copy)
    images = sorted((copy / "mav0" / "cam0" / "data").iterdir(), key=lambda p: int(p.stem))
    images[30].unlink()
    out = tmp_path / "events.jsonl"
    summary, events = run_capture(copy, policies["periodic"], out=out)
    end = events[-1]
    assert end["type"] == "session_end" and end["reason"] == "source_error" and images[30].name in end["detail"]
    assert end["frames"] == 30 and summary["end_reason"] == "source_error"
    assert keyframes(events, "learned") == [0, 5, 10, 15, 20, 25]
    # flushed: the key-shot method's last segment closed at the last frame read
    assert max(e["end_frame"] for e in events if e["type"] == "keyshot") == 29
    assert parse_lines(out.read_text()) == events


def test_a_frame_the_session_cannot_process_ends_it_cleanly(world, policies, tmp_path, monkeypatch):
    process = CaptureSession.process

    def failing(self, frame, T_world_cam=None):
        if frame.index == 12:
            raise ShapeError(f"frame {frame.index}: expected a 160x120 image")
        return process(self, frame, T_world_cam)

    monkeypatch.setattr(CaptureSession, "process", failing)
    out = tmp_path / "events.jsonl"
    summary, events = run_capture(world / "mav0" / "cam0" / "data", policies["periodic"], out=out)
    end = events[-1]
    assert end["reason"] == "processing_error" and "frame 12: ShapeError" in end["detail"]
    assert end["frames"] == 12 == summary["frames"] and keyframes(events, "learned") == [0, 5, 10]
    assert parse_lines(out.read_text()) == events


def test_truncated_video_ends_cleanly(world, policies, tmp_path):
    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    for frame in EurocSequence(world).frames():
        writer.write(cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR))
    writer.release()
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])
    summary, events = run_capture(video, policies["periodic"])
    end = events[-1]
    assert end["reason"] == "truncated" and f"of the {FRAMES} frames" in end["detail"]
    assert 10 < end["frames"] < FRAMES and summary["frames"] == end["frames"]
    assert max(e["end_frame"] for e in events if e["type"] == "keyshot") == end["frames"] - 1


def test_policy_files_with_another_contract_fail_at_load(world, policies, tmp_path, capsys):
    import onnx

    model = onnx.load(policies["periodic"])
    for entry in model.metadata_props:
        if entry.key == "keyshot.feature_names":
            entry.value = json.dumps(list(FEATURE_NAMES[:-1]) + ["optical_flow_entropy"])
    onnx.save(model, str(tmp_path / "renamed.onnx"))
    out = tmp_path / "events.jsonl"
    with pytest.raises(InputError, match="renamed.onnx.*optical_flow_entropy"):
        capture_command(world, tmp_path / "renamed.onnx", out=out)

    policy = periodic_policy(5)
    bundle = PolicyBundle.from_model(policy.model, policy.mean.numpy(), policy.std.numpy(), "x").to_dict()
    bundle["version"] = POLICY_VERSION + 1
    torch.save(bundle, tmp_path / "old.pt")
    with pytest.raises(InputError, match="old.pt.*version"):
        capture_command(world, tmp_path / "old.pt")

    (tmp_path / "junk.onnx").write_text("not a model")
    with pytest.raises(FormatError, match="junk.onnx"):
        capture_command(world, tmp_path / "junk.onnx")
    assert capsys.readouterr().out == "" and not out.exists()


def test_bad_arguments(world, policies):
    with pytest.raises(InputError, match="no such file"):
        capture_command(world / "nothing", policies["periodic"])
    with pytest.raises(InputError, match="geometric"):
        capture_command(world / "mav0" / "cam0" / "data", policies["periodic"], analytic="geometric")
    with pytest.raises(InputError, match="unknown selector"):
        capture_command(world, policies["periodic"], analytic="magic")
    with pytest.raises(InputError, match="learned"):
        CaptureSession(policies["periodic"], "learned")


def test_mono_front_end_tracks_wide_frames_at_the_width_limit():
    from keyshot_torch.tracking.mono import MonoFrontEnd
    from keyshot_torch.types import Frame

    image = cv2.resize(np.random.default_rng(0).integers(0, 256, (50, 100), dtype=np.uint8), (1000, 500),
                       interpolation=cv2.INTER_NEAREST)
    front_end = MonoFrontEnd(max_width=800)
    obs = front_end.process(Frame(0, 0, image))
    assert obs.image_size == (800, 400) and obs.num_points > 100
    assert obs.uv[:, 0].max() < 800 and obs.uv[:, 1].max() < 400
    assert MonoFrontEnd(max_width=None).process(Frame(0, 0, image)).image_size == (1000, 500)


def test_ctrl_c_ends_the_session_cleanly_and_exits_130(world, policies, tmp_path, monkeypatch, capsys):
    from keyshot_torch.cli import main

    process = CaptureSession.process

    def interrupted(self, frame, T_world_cam=None):
        if frame.index == 8:
            raise KeyboardInterrupt
        return process(self, frame, T_world_cam)

    monkeypatch.setattr(CaptureSession, "process", interrupted)
    out = tmp_path / "events.jsonl"
    code = main(["capture", str(world), "--policy", policies["periodic"], "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == 130, captured.err
    end = parse_lines(captured.out)[-1]
    assert end["type"] == "session_end" and end["reason"] == "interrupted" and end["frames"] == 8
    assert parse_lines(out.read_text()) == parse_lines(captured.out)
    assert captured.err.splitlines()[-1] == "keyshot capture: interrupted"
