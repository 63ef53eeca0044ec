"""The learned policy: features with known answers, model shapes, runtimes and their load-time checks, selector."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from keyshot_torch.errors import FormatError, InputError, ShapeError
from keyshot_torch.geometry import balance_distance, cell_counts, grid_cells
from keyshot_torch.policy.features import FEATURE_NAMES, POLICY_VERSION, PolicyFeatureExtractor, affine_residuals
from keyshot_torch.policy.model import KeyframePolicyNet, StreamingPolicy
from keyshot_torch.policy.runtime import (INPUT_NAMES, META_CONFIG_HASH, META_FEATURE_NAMES, META_MEAN,
                                          META_STATE_SIZE, META_STD, META_VERSION, OUTPUT_NAMES, OnnxOptions,
                                          OnnxPolicy, PolicyBundle, TorchPolicy, load_policy, read_bundle, save_bundle)
from keyshot_torch.selectors import make_selector, run_selector
from keyshot_torch.selectors.learned import LearnedConfig, LearnedSelector
from keyshot_torch.types import FrameObservation, ImuSamples

SIZE = (600, 450)  # diagonal 750 px
DIAGONAL = 750.0
F = len(FEATURE_NAMES)


def grid_points(n: int = 12) -> np.ndarray:
    """An n x n grid of pixel-cell centres (n a multiple of 3 puts the same count in each balance cell)."""
    steps = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(steps * SIZE[0], steps * SIZE[1])
    return np.column_stack([u.ravel(), v.ravel()])


def obs(index: int, uv: np.ndarray, ids=None, imu: ImuSamples | None = None, fps: float = 10.0
        ) -> FrameObservation:
    ids = np.arange(len(uv), dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    return FrameObservation(index=index, t_ns=int(round(index * 1e9 / fps)), image_size=SIZE, point_ids=ids,
                            uv=np.asarray(uv, dtype=float), imu=imu or ImuSamples.empty())


def features_of(extractor: PolicyFeatureExtractor, observation: FrameObservation) -> dict[str, float]:
    return dict(zip(FEATURE_NAMES, extractor.step(observation).tolist()))


def key_then(first: FrameObservation, second: FrameObservation) -> dict[str, float]:
    extractor = PolicyFeatureExtractor()
    extractor.step(first)
    extractor.mark_keyframe()
    return features_of(extractor, second)


# ----------------------------------------------------------------------------------------------------------------
# Features


def test_feature_names_are_a_fixed_unique_tuple():
    assert isinstance(FEATURE_NAMES, tuple) and len(set(FEATURE_NAMES)) == F
    assert PolicyFeatureExtractor().step(obs(0, grid_points())).shape == (F,)


def test_still_camera_gives_no_motion():
    uv = grid_points()
    f = key_then(obs(0, uv), obs(1, uv))
    assert f["tracked_fraction"] == 1.0 and f["new_point_fraction"] == 0.0
    assert f["log_matched"] == pytest.approx(math.log1p(len(uv)))
    for name in ("displacement_mean", "parallax_median", "parallax_p90", "affine_log_scale", "affine_rotation",
                 "displacement_step"):
        assert f[name] == pytest.approx(0.0, abs=1e-6), name
    assert f["frames_since_key"] == 1.0 and f["time_since_key_s"] == pytest.approx(0.1)
    assert f["grid_entropy"] == pytest.approx(1.0, abs=1e-6)  # a 12 x 12 grid spreads evenly over 3 x 3 cells


def test_image_translation_is_displacement_without_parallax():
    uv = grid_points()
    f = key_then(obs(0, uv), obs(1, uv + [30.0, 40.0]))
    assert f["displacement_mean"] == pytest.approx(50.0 / DIAGONAL, rel=1e-5)
    assert f["displacement_step"] == pytest.approx(50.0 / DIAGONAL, rel=1e-5)
    assert f["parallax_p90"] == pytest.approx(0.0, abs=1e-6)
    assert f["affine_log_scale"] == pytest.approx(0.0, abs=1e-6)


def test_zoom_and_roll_are_read_from_the_affine_map():
    uv = grid_points()
    centre = np.array(SIZE) / 2
    angle = 0.1
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = centre + 1.2 * (uv - centre) @ R.T
    f = key_then(obs(0, uv), obs(1, moved))
    assert f["affine_log_scale"] == pytest.approx(math.log(1.2), abs=1e-6)
    assert f["affine_rotation"] == pytest.approx(angle, abs=1e-6)
    assert f["parallax_median"] == pytest.approx(0.0, abs=1e-6)


def test_depth_dependent_motion_is_parallax_and_its_balance():
    uv = grid_points()
    moved = uv.copy()
    top_left = (uv[:, 0] < SIZE[0] / 3) & (uv[:, 1] < SIZE[1] / 3)
    moved[top_left] += [15.0, 0.0]  # only the near points in the top-left cell move: not an affine map
    corner = key_then(obs(0, uv), obs(1, moved))
    assert corner["parallax_p90"] > 5.0 / DIAGONAL
    bottom_right = (uv[:, 0] > 2 * SIZE[0] / 3) & (uv[:, 1] > 2 * SIZE[1] / 3)
    moved[bottom_right] -= [15.0, 0.0]  # the point-symmetric motion: residuals symmetric about the centre
    symmetric = key_then(obs(0, uv), obs(1, moved))
    assert symmetric["balance_distance"] == pytest.approx(0.0, abs=1e-6)
    assert corner["balance_distance"] > 0.3  # the parallax-weighted centre of gravity leans to the corner


def test_balance_is_the_selectors_measure_and_zero_without_parallax():
    uv = grid_points()
    moved = uv.copy()
    moved[(uv[:, 0] > 2 * SIZE[0] / 3) & (uv[:, 1] < SIZE[1] / 3)] += [12.0, 0.0]
    f = key_then(obs(0, uv), obs(1, moved))
    parallax = affine_residuals(uv / DIAGONAL, moved / DIAGONAL)[0]
    expected = balance_distance(cell_counts(grid_cells(moved, SIZE), parallax))  # the geometric selector's
    assert f["balance_distance"] == pytest.approx(expected, abs=1e-6) and expected > 0.3  # features are float32
    # too few points for the affine map and no motion: no parallax, an empty grid (NaN for the selector), 0 here
    still = key_then(obs(0, uv[:3]), obs(1, uv[:3]))
    assert still["balance_distance"] == 0.0 and np.isnan(balance_distance(np.zeros((3, 3))))


def test_lost_and_new_points():
    uv = grid_points(10)
    ids = np.arange(100)
    f = key_then(obs(0, uv, ids), obs(1, uv[:60], ids[:60]))
    assert f["tracked_fraction"] == pytest.approx(0.6) and f["new_point_fraction"] == 0.0
    replaced = np.concatenate([ids[:50], ids[50:] + 1000])
    f = key_then(obs(0, uv, ids), obs(1, uv, replaced))
    assert f["tracked_fraction"] == pytest.approx(0.5) and f["new_point_fraction"] == pytest.approx(0.5)
    assert f["tracked_fraction_step"] == pytest.approx(0.5)


def test_points_in_one_cell_have_zero_entropy_and_bad_pixels_are_ignored():
    uv = np.tile([[50.0, 50.0]], (20, 1)) + np.linspace(0, 10, 20)[:, None]
    bad = np.vstack([uv, [[np.nan, 3.0]]])
    f = key_then(obs(0, bad, np.arange(21)), obs(1, bad, np.arange(21)))
    assert f["grid_entropy"] == pytest.approx(0.0, abs=1e-9)
    assert f["tracked_fraction"] == 1.0 and f["log_matched"] == pytest.approx(math.log1p(20))


def test_no_points_and_first_frame_give_finite_values():
    extractor = PolicyFeatureExtractor()
    first = extractor.step(obs(0, np.zeros((0, 2))))
    assert np.all(np.isfinite(first)) and not first.any()
    extractor.mark_keyframe()
    later = dict(zip(FEATURE_NAMES, extractor.step(obs(1, grid_points())).tolist()))
    assert later["tracked_fraction"] == 0.0 and later["new_point_fraction"] == 1.0


def imu_block(t0_ns: int, t1_ns: int, gyro, accel, rate_hz: float = 200.0) -> ImuSamples:
    step = int(round(1e9 / rate_hz))
    t = np.arange(t0_ns + step, t1_ns + 1, step, dtype=np.int64)
    return ImuSamples(t, np.tile(np.asarray(gyro, float), (len(t), 1)), np.tile(np.asarray(accel, float), (len(t), 1)))


def test_imu_rotation_rate_and_acceleration_change():
    uv = grid_points()
    extractor = PolicyFeatureExtractor(imu_window_s=0.1)
    gravity = [0.0, 0.0, 9.81]
    extractor.step(obs(0, uv, imu=imu_block(-100_000_000, 0, [0, 0, 0], gravity)))
    extractor.mark_keyframe()
    omega = [0.0, 0.0, 0.5]
    for i in range(1, 11):  # one second at 10 fps: 0.5 rad about z; the acceleration steps by 2 m/s^2 at frame 6
        accel = [2.0, 0.0, 9.81] if i >= 6 else gravity
        f = features_of(extractor, obs(i, uv, imu=imu_block((i - 1) * 100_000_000, i * 100_000_000, omega, accel)))
        if i == 5:  # settle_s = 0.5: frame 5 is the settled reference
            assert f["accel_change"] == pytest.approx(0.0, abs=1e-9)
        if i == 6:
            assert f["accel_change_step"] == pytest.approx(2.0, abs=1e-9)
            assert f["accel_change_settled"] == pytest.approx(2.0, abs=1e-9)
    assert f["rotation_since_key"] == pytest.approx(0.5, abs=1e-6)
    assert f["gyro_rate_mean"] == pytest.approx(0.5) and f["gyro_rate_now"] == pytest.approx(0.5)
    assert f["accel_change"] == pytest.approx(2.0, abs=1e-9) and f["accel_change_step"] == pytest.approx(0.0)
    assert f["accel_change_settled"] == pytest.approx(2.0, abs=1e-9)
    assert f["time_since_key_s"] == pytest.approx(1.0) and f["frames_since_key"] == 10.0


def test_mark_keyframe_needs_a_frame():
    with pytest.raises(RuntimeError):
        PolicyFeatureExtractor().mark_keyframe()


# ----------------------------------------------------------------------------------------------------------------
# Model


def test_model_shapes_state_and_size():
    torch.manual_seed(0)
    model = KeyframePolicyNet(hidden_size=16).eval()
    logit, state = model(torch.randn(3, F), model.initial_state(3))
    assert logit.shape == (3,) and state.shape == (3, 16)
    assert 1000 < sum(p.numel() for p in KeyframePolicyNet().parameters()) < 20000


def test_streaming_steps_equal_the_sequence_forward():
    torch.manual_seed(0)
    model = KeyframePolicyNet().eval()
    x = torch.randn(2, 7, F)
    with torch.no_grad():
        logits, last = model.forward_sequence(x)
        state = model.initial_state(2)
        for t in range(7):
            step, state = model(x[:, t], state)
            assert torch.allclose(step, logits[:, t], atol=1e-6)
    assert torch.allclose(state, last, atol=1e-6)


def test_model_rejects_wrong_shapes():
    model = KeyframePolicyNet()
    with pytest.raises(ShapeError, match=rf"\(B, {F}\)"):
        model(torch.zeros(2, F + 1), model.initial_state(2))
    with pytest.raises(ShapeError, match="state"):
        model(torch.zeros(2, F), model.initial_state(3))
    with pytest.raises(ShapeError):
        StreamingPolicy(model, torch.zeros(3), torch.ones(3))


def constant_policy(probability: float) -> StreamingPolicy:
    """A policy whose output is ``probability`` whatever the input (zero weights, head bias = logit)."""
    model = KeyframePolicyNet()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.head[2].bias.fill_(math.log(probability / (1 - probability)))
    return StreamingPolicy(model, torch.zeros(F), torch.ones(F)).eval()


def test_normalisation_is_applied_inside_the_streaming_policy():
    torch.manual_seed(0)
    model = KeyframePolicyNet().eval()
    mean, std = torch.randn(F), torch.rand(F) + 0.5
    x, h = torch.randn(4, F), torch.randn(4, 32)
    with torch.no_grad():
        p, _ = StreamingPolicy(model, mean, std)(x, h)
        logit, _ = model((x - mean) / std, h)
    assert torch.allclose(p, torch.sigmoid(logit))


# ----------------------------------------------------------------------------------------------------------------
# Runtimes and policy files


def bundle_of(policy: StreamingPolicy, **changes) -> dict:
    data = PolicyBundle.from_model(policy.model, policy.mean.numpy(), policy.std.numpy(), "abc").to_dict()
    data.update(changes)
    return data


def test_torch_policy_round_trip_and_call_shapes(tmp_path):
    torch.manual_seed(1)
    policy = StreamingPolicy(KeyframePolicyNet(), torch.randn(F), torch.rand(F) + 0.5)
    path = save_bundle(PolicyBundle.from_model(policy.model, policy.mean.numpy(), policy.std.numpy(), "abc"),
                       tmp_path / "policy.pt")
    loaded = TorchPolicy.load(path)
    x = np.random.default_rng(0).standard_normal((3, F)).astype(np.float32)
    p, h = loaded.step(x, None)
    expected, _ = TorchPolicy(policy).step(x)
    assert p.shape == (3,) and h.shape == (3, 32) and np.allclose(p, expected, atol=1e-7)
    single, state = loaded.step(x[0])
    assert isinstance(single, float) and state.shape == (32,) and single == pytest.approx(float(p[0]), abs=1e-7)
    assert read_bundle(path).config_hash == "abc"
    with pytest.raises(ShapeError):
        loaded.step(np.zeros(F - 1))


@pytest.mark.parametrize("change, message", [
    ({"feature_names": list(FEATURE_NAMES[:-1]) + ["optical_flow_entropy"]}, "optical_flow_entropy"),
    ({"feature_names": list(reversed(FEATURE_NAMES))}, "another order"),
    ({"version": POLICY_VERSION + 1}, "version"),
])
def test_policy_file_with_another_contract_fails_at_load(tmp_path, change, message):
    path = tmp_path / "policy.pt"
    torch.save(bundle_of(constant_policy(0.3), **change), path)
    with pytest.raises(InputError, match=message):
        TorchPolicy.load(path)
    with pytest.raises(InputError, match=message):
        LearnedSelector(LearnedConfig(policy=str(path), runtime="torch"))


def test_missing_and_foreign_policy_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_policy(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_text("hello")
    with pytest.raises(FormatError, match="junk.pt"):
        load_policy(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(FormatError, match="not a policy file"):
        load_policy(tmp_path / "other.pt")
    with pytest.raises(InputError, match="runtime"):
        load_policy(tmp_path / "other.pt", runtime="tflite")


def tiny_onnx(path, metadata: dict[str, str], features: int = F, state: int = 4, state_out: int | None = None,
              one_stream: bool = False) -> None:
    """A hand-built graph with the policy's I/O: probability = sigmoid(mean(features)), state_out = state.

    ``features``, ``state``, ``state_out`` are the declared sizes; ``one_stream`` reshapes the probability to
    ``(1,)`` inside the graph, so the declared shapes are right but a batch of two fails at run time."""
    import onnx
    from onnx import TensorProto, helper

    nodes = [helper.make_node("ReduceMean", ["features"], ["mean"], axes=[1], keepdims=0)]
    initializers = []
    if one_stream:
        initializers.append(helper.make_tensor("one", TensorProto.INT64, [1], [1]))
        nodes.append(helper.make_node("Reshape", ["mean", "one"], ["mean_one"]))
    nodes += [helper.make_node("Sigmoid", ["mean_one" if one_stream else "mean"], ["probability"]),
              helper.make_node("Identity", ["state"], ["state_out"])]
    graph = helper.make_graph(
        nodes, "tiny", [helper.make_tensor_value_info(INPUT_NAMES[0], TensorProto.FLOAT, ["batch", features]),
                        helper.make_tensor_value_info(INPUT_NAMES[1], TensorProto.FLOAT, ["batch", state])],
        [helper.make_tensor_value_info(OUTPUT_NAMES[0], TensorProto.FLOAT, ["batch"]),
         helper.make_tensor_value_info(OUTPUT_NAMES[1], TensorProto.FLOAT, ["batch", state_out or state])],
        initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def good_metadata(**changes) -> dict[str, str]:
    meta = {META_FEATURE_NAMES: json.dumps(list(FEATURE_NAMES)), META_VERSION: str(POLICY_VERSION),
            META_MEAN: json.dumps([0.0] * F), META_STD: json.dumps([1.0] * F), META_CONFIG_HASH: "abc",
            META_STATE_SIZE: "4"}
    meta.update(changes)
    return meta


@pytest.fixture
def home(tmp_path, monkeypatch):
    """onnxruntime writes a cache under ~ when imported: keep it in the test's folder."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return tmp_path


def test_onnx_policy_runs_a_graph_with_valid_metadata(home):
    tiny_onnx(home / "ok.onnx", good_metadata())
    policy = OnnxPolicy(home / "ok.onnx")
    x = np.full((2, F), 0.5, dtype=np.float32)
    p, h = policy.step(x, np.ones((2, 4)))
    assert np.allclose(p, 1 / (1 + math.exp(-0.5))) and np.array_equal(h, np.ones((2, 4)))
    single, state = policy.step(x[0])
    assert single == pytest.approx(1 / (1 + math.exp(-0.5)), abs=1e-6) and state.shape == (4,)
    assert policy.config_hash == "abc" and policy.state_size == 4


def test_both_runtimes_share_the_contract_state_and_step(home):
    tiny_onnx(home / "ok.onnx", good_metadata())
    runtimes = (OnnxPolicy(home / "ok.onnx"), TorchPolicy(StreamingPolicy(KeyframePolicyNet(hidden_size=4),
                                                                          torch.zeros(F), torch.ones(F))))
    x = np.full((3, F), 0.25, dtype=np.float32)
    for policy in runtimes:
        assert policy.feature_names == FEATURE_NAMES and policy.state_size == 4
        assert policy.initial_state().shape == (4,) and policy.initial_state(3).shape == (3, 4)
        assert not policy.initial_state(3).any() and policy.initial_state().dtype == np.float32
        p_none, h_none = policy.step(x)
        p_zero, h_zero = policy.step(x, policy.initial_state(3))
        assert np.array_equal(p_none, p_zero) and np.array_equal(h_none, h_zero)
        with pytest.raises(ShapeError, match="state must be"):
            policy.step(x, np.zeros((2, 4)))


@pytest.mark.parametrize("changes, error, message", [
    ({META_FEATURE_NAMES: json.dumps(["tracked_fraction", "parallax_median"])}, InputError, "missing"),
    ({META_VERSION: str(POLICY_VERSION + 1)}, InputError, "version"),
    ({META_MEAN: "not json"}, FormatError, "metadata"),
])
def test_onnx_policy_with_another_contract_fails_at_load(home, changes, error, message):
    tiny_onnx(home / "bad.onnx", good_metadata(**changes))
    with pytest.raises(error, match=message):
        OnnxPolicy(home / "bad.onnx")
    with pytest.raises(error, match=message):
        make_selector("learned", {"policy": str(home / "bad.onnx")})


@pytest.mark.parametrize("graph, changes, message", [
    ({"features": 7}, {}, r"features: expected a float tensor of shape \[batch, 20\].*got tensor\(float\) of shape "
                          r"\['batch', 7\]"),
    ({}, {META_STATE_SIZE: "8"}, r"state: expected a float tensor of shape \[batch, 8\] .*state size 8"),
    ({"state": 4, "state_out": 5}, {}, r"state_out: expected a float tensor of shape \[batch, 4\]"),
    ({}, {META_STATE_SIZE: "0"}, "expected a state size >= 1"),
    ({}, {META_STATE_SIZE: "four"}, "unreadable ONNX metadata"),
    ({}, {META_MEAN: json.dumps([0.0] * (F - 1))}, r"20 normalisation values, got 4, mean \(19,\)"),
    ({}, {META_STD: json.dumps([[1.0]] * F)}, r"std \(20, 1\)"),
    ({"one_stream": True}, {}, "the graph fails on a batch of 2"),
])
def test_onnx_policy_with_other_shapes_fails_at_load(home, graph, changes, message):
    tiny_onnx(home / "shape.onnx", good_metadata(**changes), **graph)
    with pytest.raises(FormatError, match=message):
        OnnxPolicy(home / "shape.onnx")
    with pytest.raises(FormatError, match=message):
        make_selector("learned", {"policy": str(home / "shape.onnx")})


def test_onnx_without_metadata_or_not_onnx(home):
    tiny_onnx(home / "bare.onnx", {})
    with pytest.raises(FormatError, match="metadata lacks"):
        OnnxPolicy(home / "bare.onnx")
    (home / "text.onnx").write_text("not a model")
    with pytest.raises(FormatError, match="text.onnx"):
        OnnxPolicy(home / "text.onnx")


# ----------------------------------------------------------------------------------------------------------------
# The learned selector


def moving_sequence(n: int = 8) -> list[FrameObservation]:
    uv = grid_points()
    return [obs(i, uv + [5.0 * i, 0.0]) for i in range(n)]


@pytest.mark.parametrize("probability, keyframes", [(0.9, 8), (0.1, 1)])
def test_learned_selector_thresholds_the_probability(probability, keyframes):
    selector = LearnedSelector(LearnedConfig(threshold=0.5), policy=TorchPolicy(constant_policy(probability)))
    decisions, stats = run_selector(selector, moving_sequence())
    assert sum(d.is_keyframe for d in decisions) == keyframes
    assert decisions[0].reason == "first" and all(d.reason == "learned" for d in decisions[1:] if d.is_keyframe)
    assert list(stats[0]) == ["probability", *FEATURE_NAMES]
    assert stats[3]["probability"] == pytest.approx(probability, abs=1e-6)
    # features are relative to the selector's own key-frames: every frame is one frame after a key-frame at 0.9
    assert stats[5]["frames_since_key"] == (1.0 if keyframes == 8 else 5.0)


def test_learned_selector_without_policy_is_listed_but_cannot_run():
    selector = make_selector("learned")
    assert selector.latency == 0
    with pytest.raises(InputError, match="no policy"):
        selector.process(moving_sequence(1)[0])
    with pytest.raises(InputError, match="threshold"):
        make_selector("learned", {"threshold": 1.5})


def test_fast_feature_helpers_equal_their_numpy_definitions():
    from keyshot_torch.geometry import so3_exp, so3_log
    from keyshot_torch.policy.features import _match, _rotation_angle, _Tracks

    rng = np.random.default_rng(5)
    for n_a, n_b in ((0, 5), (5, 0), (300, 200), (50, 400)):
        a = _Tracks(np.sort(rng.choice(1000, n_a, replace=False)).astype(np.int64), np.zeros((n_a, 2)))
        b = _Tracks(np.sort(rng.choice(1000, n_b, replace=False)).astype(np.int64), np.zeros((n_b, 2)))
        _, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
        got_a, got_b = _match(a, b)
        assert np.array_equal(got_a, ia) and np.array_equal(got_b, ib)
    for angle in (0.0, 1e-9, 0.3, 2.0, 3.1, math.pi):  # both sides of so3_log's 120-degree switch
        R = so3_exp(angle * np.array([0.6, -0.8, 0.0]))
        assert _rotation_angle(R) == pytest.approx(float(np.linalg.norm(so3_log(R))), abs=1e-12)
    uv = rng.uniform(0.0, 1.0, (200, 2))
    moved = uv @ np.array([[1.1, 0.2], [-0.1, 0.9]]) + 0.05 + rng.normal(0.0, 1e-3, (200, 2))
    design = np.column_stack([uv - uv.mean(axis=0), np.ones(200)])
    solution, *_ = np.linalg.lstsq(design, moved, rcond=None)
    expected = np.linalg.norm(moved - design @ solution, axis=1)
    assert np.allclose(affine_residuals(uv, moved)[0], expected, atol=1e-12)
    line = np.column_stack([np.linspace(0, 1, 30), 2 * np.linspace(0, 1, 30)])  # collinear: the lstsq branch
    residuals, log_scale, _ = affine_residuals(line, line + 0.1)
    assert np.allclose(residuals, 0.0, atol=1e-12) and np.isfinite(log_scale)


def test_a_frame_against_itself_has_no_parallax_and_no_balance():
    rng = np.random.default_rng(6)
    uv = rng.uniform([0, 0], SIZE, (300, 2))
    f = features_of(PolicyFeatureExtractor(), obs(0, uv))  # the first frame is compared with itself
    assert f["parallax_p90"] == 0.0 and f["balance_distance"] == 0.0


# ----------------------------------------------------------------------------------------------------------------
# The lean export and the bound step


def normalised_bundle(tmp_path):
    """A seeded network behind a normalisation with an offset, spread scales and one constant feature (std 0,
    floored): the lean graph folds 1 / std into the weights."""
    torch.manual_seed(3)
    rng = np.random.default_rng(3)
    mean, std = rng.normal(0.0, 5.0, F), rng.uniform(0.01, 20.0, F)
    std[4] = 0.0
    bundle = PolicyBundle.from_model(KeyframePolicyNet(), mean, std, "folded")
    return bundle, save_bundle(bundle, tmp_path / "policy.pt")


def stream_features(bundle, frames: int, seed: int = 4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = (bundle.mean + np.maximum(bundle.std, 1e-3) * rng.standard_normal((frames, F))).astype(np.float32)
    x[:, 4] = bundle.mean[4]  # the constant feature sits at its mean
    return x


def test_lean_export_is_small_and_agrees_with_torch_on_streams_and_batches(home):
    import onnx

    from export.onnx import export_policy

    bundle, path = normalised_bundle(home)
    onnx_path = export_policy(path, home / "lean.onnx", features=stream_features(bundle, 300))
    assert [n.op_type for n in onnx.load(str(onnx_path)).graph.node].count("GRU") == 1
    assert onnx_path.stat().st_size <= 50 * 1024  # the size budget, for the default network size
    torch_policy, onnx_policy = TorchPolicy(bundle.build()), OnnxPolicy(onnx_path)
    x = stream_features(bundle, 60)
    h_torch = h_onnx = None
    for t, features in enumerate(x):
        p_torch, h_torch = torch_policy.step(features, h_torch)
        p_onnx, h_onnx = onnx_policy.step(features, h_onnx)
        assert abs(p_torch - p_onnx) <= 1e-5 and np.abs(h_torch - h_onnx).max() <= 1e-5, t
    batch = np.stack([x[:20], x[20:40], x[40:]], axis=1)  # three streams
    h_torch = h_onnx = None
    for features in batch:
        p_torch, h_torch = torch_policy.step(features, h_torch)
        p_onnx, h_onnx = onnx_policy.step(features, h_onnx)
        assert p_onnx.shape == (3,) and np.abs(p_torch - p_onnx).max() <= 1e-5
        assert np.abs(h_torch - h_onnx).max() <= 1e-5


@pytest.mark.parametrize("exporter", ["dynamo", "torchscript"])
def test_traced_exporters_still_pass_the_parity_check(home, exporter):
    from export.onnx import export_policy_with_report

    bundle, path = normalised_bundle(home)
    onnx_path, report = export_policy_with_report(path, home / f"{exporter}.onnx",
                                                  features=stream_features(bundle, 200), exporter=exporter)
    assert report.ok and report.frames == 200
    assert OnnxPolicy(onnx_path).step(stream_features(bundle, 1)[0])[1].shape == (32,)


def test_lean_export_refuses_weights_of_another_shape(home):
    from export.onnx import export_policy, lean_graph

    bundle, path = normalised_bundle(home)
    broken = dict(bundle.state_dict)
    broken["gru.weight_hh_l0"] = broken["gru.weight_hh_l0"][:, :5]
    with pytest.raises(FormatError, match=r"gru.weight_hh_l0 of shape \(96, 32\)"):
        lean_graph(PolicyBundle(**{**bundle.__dict__, "state_dict": broken}))
    with pytest.raises(InputError, match="exporter"):
        export_policy(path, home / "p.onnx", exporter="tflite")
    assert not (home / "p.onnx").exists()


def test_bound_step_equals_session_run_and_returns_fresh_state(home):
    from export.onnx import export_policy

    bundle, path = normalised_bundle(home)
    onnx_path = export_policy(path, home / "lean.onnx", features=stream_features(bundle, 300))
    bound, plain = OnnxPolicy(onnx_path), OnnxPolicy(onnx_path, OnnxOptions(io_binding=False))
    assert bound._bound is not None and plain._bound is None
    states, h_bound, h_plain = [], None, None
    for features in stream_features(bundle, 30):
        p_bound, h_bound = bound.step(features, h_bound)
        p_plain, h_plain = plain.step(features.astype(np.float64).tolist(), h_plain)
        assert isinstance(p_bound, float) and p_bound == p_plain and np.array_equal(h_bound, h_plain)
        states.append(h_bound.copy())
        h_bound = h_bound.astype(np.float64)  # any float state is accepted, as on the batched path
    first, _ = bound.step(stream_features(bundle, 1)[0])
    again, _ = bound.step(stream_features(bundle, 1)[0], np.zeros(32))
    assert first == again
    kept = bound.step(stream_features(bundle, 1)[0])[1]
    snapshot = kept.copy()
    bound.step(stream_features(bundle, 1, seed=9)[0], kept)
    assert np.array_equal(kept, snapshot)  # the returned state is not the bound output buffer
    with pytest.raises(ShapeError, match="state must be"):
        bound.step(stream_features(bundle, 1)[0], np.zeros(31))


def test_concurrent_steps_of_one_policy_keep_their_streams_apart(home):
    import threading

    from export.onnx import export_policy

    bundle, path = normalised_bundle(home)
    policy = OnnxPolicy(export_policy(path, home / "lean.onnx", features=stream_features(bundle, 300)))
    streams = [stream_features(bundle, 200, seed=s) for s in range(4)]

    def run(x):
        probabilities, state = [], None
        for features in x:
            p, state = policy.step(features, state)
            probabilities.append(p)
        return probabilities

    expected = [run(x) for x in streams]
    with policy._bound.lock:  # the bound buffers are busy: the step takes session.run and answers the same
        assert run(streams[0][:20]) == expected[0][:20]
    results = [None] * len(streams)
    threads = [threading.Thread(target=lambda i=i: results.__setitem__(i, run(streams[i]))) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == expected


@pytest.mark.parametrize("options", [
    OnnxOptions(intra_op_threads=0), OnnxOptions(intra_op_threads=2, allow_spinning=True),
    OnnxOptions(graph_optimization="disable"), OnnxOptions(graph_optimization="basic", execution_mode="parallel"),
    OnnxOptions(cpu_mem_arena=False, mem_pattern=False)])
def test_session_options_do_not_change_the_answer(home, options):
    tiny_onnx(home / "ok.onnx", good_metadata())
    x = np.linspace(-1, 1, F, dtype=np.float32)
    p, h = OnnxPolicy(home / "ok.onnx", options).step(x)
    p_default, h_default = OnnxPolicy(home / "ok.onnx").step(x)
    assert p == p_default and np.array_equal(h, h_default)


@pytest.mark.parametrize("changes, message", [
    ({"execution_mode": "async"}, "execution_mode"), ({"graph_optimization": "max"}, "graph_optimization"),
    ({"intra_op_threads": -1}, "intra_op_threads"), ({"inter_op_threads": 1.5}, "inter_op_threads"),
    ({"intra_op_threads": True}, "intra_op_threads")])
def test_onnx_options_refuse_unknown_values(changes, message):
    with pytest.raises(InputError, match=message):
        OnnxOptions(**changes)
