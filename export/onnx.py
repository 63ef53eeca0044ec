"""Export of a trained policy to ONNX, with its contract in the metadata and a parity check against torch.

The exported graph computes :class:`~keyshot_torch.policy.model.StreamingPolicy`: inputs ``features (B, F)`` (raw, as
:class:`~keyshot_torch.policy.features.PolicyFeatureExtractor` computes them; the normalisation is inside the
graph) and ``state (B, H)``; outputs ``probability (B,)`` and ``state_out (B, H)``; the batch axis is dynamic, so
one stream (B = 1) or many can be run. The metadata (``keyshot.*`` keys, see :mod:`keyshot_torch.policy.runtime`)
holds the feature names, the normalisation mean and std (JSON lists; informative, the graph already applies them),
the policy version, the training config hash and the state size; :class:`~keyshot_torch.policy.runtime.OnnxPolicy`
checks names and version when it loads the file.

Exporters (:data:`EXPORTERS`, default :data:`DEFAULT_EXPORTER`): ``"lean"`` writes the one-step graph directly from
the weights (:func:`lean_graph`: 11 nodes, the GRU as one ONNX ``GRU`` node, the normalisation's division folded
into the weights, the head as ``Gemm`` + ``MatMul``); ``"dynamo"`` (torch's default exporter) and
``"torchscript"`` (deprecated) trace the torch module and give 28 and 22 nodes (after onnxruntime's optimisation 29
and 18: reshapes, transposes and gathers around the GRU and a 3D head that is not fused into ``Gemm``). The step of a
policy is onnxruntime's per-node overhead more than compute, so the lean graph is the fastest (about 0.85x of the
torchscript graph's ``session.run`` and 0.65x of dynamo's; ``benchmarks/bench_policy_latency.py --compare-options``)
and the smallest file. Every exporter's graph passes the same parity check.

Parity check (:func:`check_parity`): torch and onnxruntime stream the same recorded features, each resetting its
state at its own key-frames (``probability > threshold``), and must agree on every probability to ``atol`` and on
every decision; a batch of two streams checks the dynamic batch axis. The recorded features are the
``parity_features.npz`` that training writes beside ``policy.pt`` (the features of a test roll-out), or
``features`` given by the caller; without either, 500 frames drawn from the normalisation's Gaussian (seed 0).
"""
from __future__ import annotations

import json
import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.files import check_output, write_atomic
from keyshot_torch.policy.features import FEATURE_NAMES, check_threshold
from keyshot_torch.policy.runtime import (
    INPUT_NAMES,
    META_CONFIG_HASH,
    META_FEATURE_NAMES,
    META_MEAN,
    META_STATE_SIZE,
    META_STD,
    META_VERSION,
    OUTPUT_NAMES,
    OnnxPolicy,
    TorchPolicy,
    read_bundle,
)
from keyshot_torch.selectors.learned import LearnedConfig

PARITY_ATOL = 1e-5
EXPORTERS = ("lean", "dynamo", "torchscript")
DEFAULT_EXPORTER = "lean"
TORCH_REGISTRATION_LOGGER = "torch.onnx._internal.exporter._registration"
OPSET = 20


@dataclass(frozen=True)
class ParityReport:
    """Torch against onnxruntime on ``frames`` streamed frames."""

    frames: int
    max_abs_difference: float
    decisions_equal: bool
    keyframes_torch: int
    keyframes_onnx: int
    batch_max_abs_difference: float
    atol: float

    @property
    def ok(self) -> bool:
        return self.decisions_equal and max(self.max_abs_difference, self.batch_max_abs_difference) <= self.atol


def _stream(policy, features: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Probabilities and decisions of one stream, the state reset at each key-frame (frame 0 is one)."""
    probabilities, decisions, state = np.zeros(len(features)), np.zeros(len(features), bool), None
    for t, x in enumerate(features):
        probabilities[t], state = policy.step(x, state)
        decisions[t] = t == 0 or probabilities[t] > threshold
        if decisions[t]:
            state = None
    return probabilities, decisions


def check_parity(torch_policy: TorchPolicy, onnx_policy: OnnxPolicy, features: np.ndarray,
                 threshold: float = LearnedConfig.threshold, atol: float = PARITY_ATOL) -> ParityReport:
    """Compare the two runtimes on recorded ``features`` (``(N, F)``); see the module docstring."""
    features = np.asarray(features, dtype=np.float32)
    p_torch, d_torch = _stream(torch_policy, features, threshold)
    p_onnx, d_onnx = _stream(onnx_policy, features, threshold)
    pair = np.stack([features, features[::-1]], axis=1)  # two streams in one batch
    batch_diff, state_torch, state_onnx = 0.0, None, None
    for x in pair[:200]:
        a, state_torch = torch_policy.step(x, state_torch)
        b, state_onnx = onnx_policy.step(x, state_onnx)
        batch_diff = max(batch_diff, float(np.abs(a - b).max()))
    return ParityReport(len(features), float(np.abs(p_torch - p_onnx).max()), bool(np.array_equal(d_torch, d_onnx)),
                        int(d_torch.sum()), int(d_onnx.sum()), batch_diff, atol)


def _recorded_features(checkpoint: Path, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        path = folder / "parity_features.npz"
        if path.is_file():
            with np.load(path) as data:
                return data["features"]
    rng = np.random.default_rng(0)
    return (mean + std * rng.standard_normal((500, len(mean)))).astype(np.float32)


def export_policy(checkpoint: str | Path, out_path: str | Path, *, features: np.ndarray | None = None,
                  threshold: float = LearnedConfig.threshold, exporter: str = DEFAULT_EXPORTER) -> Path:
    """Write the policy of ``checkpoint`` to ``out_path`` as ONNX (see :func:`export_policy_with_report`).

    Returns:
        ``out_path``.
    """
    return export_policy_with_report(checkpoint, out_path, features=features, threshold=threshold,
                                     exporter=exporter)[0]


def export_policy_with_report(checkpoint: str | Path, out_path: str | Path, *, features: np.ndarray | None = None,
                              threshold: float = LearnedConfig.threshold, exporter: str = DEFAULT_EXPORTER
                              ) -> tuple[Path, ParityReport]:
    """Write the policy of ``checkpoint`` (``policy.pt`` or the Lightning ``last.ckpt``) to ``out_path`` as ONNX.

    ``exporter`` is one of :data:`EXPORTERS` (see the module docstring). The file appears only when the parity
    check passes.

    Returns:
        ``out_path`` and the parity report.

    Raises:
        InputError, FormatError: a missing or foreign checkpoint, or one trained on other features / version; an
            unknown exporter.
        RuntimeError: onnxruntime and torch disagree (the file is not written).
    """
    checkpoint, out_path = Path(checkpoint), Path(out_path)
    threshold = check_threshold(threshold, "export threshold")
    if exporter not in EXPORTERS:
        raise InputError(f"ONNX exporter: expected one of {list(EXPORTERS)}, got {exporter!r}")
    if out_path.suffix != ".onnx":
        raise InputError(f"{out_path}: the exported policy file must end in .onnx")
    check_output(out_path, (checkpoint,), kind="file")
    bundle = read_bundle(checkpoint)
    policy = bundle.build()
    example = (torch.zeros(2, len(FEATURE_NAMES)), torch.zeros(2, bundle.hidden_size))
    report = None

    def write(staging: Path) -> None:
        nonlocal report
        if exporter == "lean":
            import onnx

            onnx.save(lean_graph(bundle, checkpoint), str(staging))
        else:
            _export_graph(policy, example, staging, exporter == "dynamo")
        _write_metadata(staging, {
            META_FEATURE_NAMES: json.dumps(list(bundle.feature_names)), META_VERSION: str(bundle.version),
            META_MEAN: json.dumps([float(v) for v in bundle.mean]),
            META_STD: json.dumps([float(v) for v in bundle.std]),
            META_CONFIG_HASH: bundle.config_hash, META_STATE_SIZE: str(bundle.hidden_size)})
        recorded = features if features is not None else _recorded_features(checkpoint, bundle.mean, bundle.std)
        report = check_parity(TorchPolicy(policy), OnnxPolicy(staging), recorded, threshold)
        if not report.ok:
            raise RuntimeError(f"{out_path}: onnxruntime disagrees with torch: {report}")

    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out_path, write, (checkpoint,), keep_suffix=True)
    return out_path, report


def lean_graph(bundle, source: str | Path = "policy"):
    """The one-step graph of ``bundle``'s :class:`StreamingPolicy`, written node by node (an ``onnx.ModelProto``).

    With ``x = features - mean`` and ``s = 1 / std`` (std floored as in :class:`StreamingPolicy`)::

        h'   = GRU(x; W_ih * s, W_hh, b_ih, b_hh; h)          one ONNX GRU node, torch's gate order r, z, n
                                                              mapped to ONNX's z, r, h, linear_before_reset = 1
        a    = relu([x, h'] @ [W1_x * s, W1_h]^T + b1)        Gemm, Relu
        p    = sigmoid(a @ w2 + b2)                           MatMul (to (B,)), Add, Sigmoid

    Folding ``1 / std`` into the weights (not ``mean / std`` into the biases) keeps a feature equal to its mean an
    exact zero, as in torch. The weights are combined in float64 and stored as float32.

    Shape: features ``(B, F)``, state ``(B, H)`` -> probability ``(B,)``, state_out ``(B, H)``.

    Raises:
        FormatError: the state dict is not that of a one-layer :class:`KeyframePolicyNet` of the bundle's sizes.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from keyshot_torch.policy.model import MIN_STD

    F, H = len(bundle.feature_names), bundle.hidden_size
    sizes = {"gru.weight_ih_l0": (3 * H, F), "gru.weight_hh_l0": (3 * H, H), "gru.bias_ih_l0": (3 * H,),
             "gru.bias_hh_l0": (3 * H,), "head.0.weight": (bundle.head_size, F + H),
             "head.0.bias": (bundle.head_size,), "head.2.weight": (1, bundle.head_size), "head.2.bias": (1,)}
    weights = {}
    for key, shape in sizes.items():
        value = bundle.state_dict.get(key)
        if value is None or tuple(value.shape) != shape:
            raise FormatError(source, f"policy weights: expected {key} of shape {shape}, got "
                                      f"{None if value is None else tuple(value.shape)}")
        weights[key] = value.detach().cpu().double().numpy()
    mean = np.asarray(bundle.mean, np.float64)
    scale = 1.0 / np.maximum(np.asarray(bundle.std, np.float64), MIN_STD)

    def onnx_gates(w: np.ndarray) -> np.ndarray:  # torch's (r, z, n) blocks -> ONNX's (z, r, h)
        r, z, n = np.split(w, 3, axis=0)
        return np.concatenate([z, r, n], axis=0)

    w1 = weights["head.0.weight"]
    tensors = {"mean": mean, "axis0": np.array([0], np.int64),
               "W": onnx_gates(weights["gru.weight_ih_l0"] * scale)[None],
               "R": onnx_gates(weights["gru.weight_hh_l0"])[None],
               "B": np.concatenate([onnx_gates(weights["gru.bias_ih_l0"]),
                                    onnx_gates(weights["gru.bias_hh_l0"])])[None],
               "W1": np.concatenate([w1[:, :F] * scale, w1[:, F:]], axis=1), "b1": weights["head.0.bias"],
               "w2": weights["head.2.weight"][0], "b2": weights["head.2.bias"]}
    initializers = [numpy_helper.from_array(v if v.dtype == np.int64 else v.astype(np.float32), k)
                    for k, v in tensors.items()]
    (features, state_in), (probability, state_out) = INPUT_NAMES, OUTPUT_NAMES
    node = helper.make_node
    nodes = [node("Sub", [features, "mean"], ["centred"]),
             node("Unsqueeze", ["centred", "axis0"], ["sequence"]),  # (1, B, F): a sequence of one step
             node("Unsqueeze", [state_in, "axis0"], ["initial_h"]),
             node("GRU", ["sequence", "W", "R", "B", "", "initial_h"], ["", "last_h"], hidden_size=H,
                  linear_before_reset=1),
             node("Squeeze", ["last_h", "axis0"], [state_out]),
             node("Concat", ["centred", state_out], ["head_in"], axis=1),
             node("Gemm", ["head_in", "W1", "b1"], ["head_pre"], transB=1),
             node("Relu", ["head_pre"], ["head_hidden"]),
             node("MatMul", ["head_hidden", "w2"], ["logit_w"]),
             node("Add", ["logit_w", "b2"], ["logit"]),
             node("Sigmoid", ["logit"], [probability])]
    graph = helper.make_graph(
        nodes, "keyshot_policy",
        [helper.make_tensor_value_info(features, TensorProto.FLOAT, ["batch", F]),
         helper.make_tensor_value_info(state_in, TensorProto.FLOAT, ["batch", H])],
        [helper.make_tensor_value_info(probability, TensorProto.FLOAT, ["batch"]),
         helper.make_tensor_value_info(state_out, TensorProto.FLOAT, ["batch", H])],
        initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="keyshot export")
    onnx.checker.check_model(model)
    return model


class _SkipTorchvisionNote(logging.Filter):
    """Drops the dynamo exporter's "torchvision is not installed. Skipping torchvision::..." notes (one per
    torchvision operator it registers; this graph uses none)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("torchvision is not installed")


def _export_graph(policy: torch.nn.Module, example: tuple, path: Path, dynamo: bool) -> None:
    names = {"input_names": list(INPUT_NAMES), "output_names": list(OUTPUT_NAMES)}
    registration = logging.getLogger(TORCH_REGISTRATION_LOGGER)
    note_filter = _SkipTorchvisionNote()
    registration.addFilter(note_filter)
    try:
        _run_exporter(policy, example, path, dynamo, names)
    finally:
        registration.removeFilter(note_filter)


def _run_exporter(policy: torch.nn.Module, example: tuple, path: Path, dynamo: bool, names: dict) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # both exporters warn at length about internals of nn.GRU
        if dynamo:
            batch = torch.export.Dim("batch")
            program = torch.onnx.export(policy, example, dynamo=True, verbose=False, opset_version=OPSET,
                                        dynamic_shapes={"features": {0: batch}, "state": {0: batch}}, **names)
            program.save(str(path))
        else:
            axes = {name: {0: "batch"} for name in INPUT_NAMES + OUTPUT_NAMES}
            torch.onnx.export(policy, example, str(path), dynamo=False, opset_version=OPSET, dynamic_axes=axes,
                              **names)


def _write_metadata(path: Path, metadata: dict[str, str]) -> None:
    """Set the model's metadata to ``metadata``; drop the exporter's per-node notes (source stack traces with
    local paths, which also double the file size)."""
    import onnx

    model = onnx.load(str(path))
    for node in model.graph.node:
        del node.metadata_props[:]
        node.doc_string = ""
    del model.metadata_props[:]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def parity_summary(report: ParityReport) -> str:
    return (f"parity on {report.frames} frames: max |p_torch - p_onnx| = {report.max_abs_difference:.2e} "
            f"(batch of 2: {report.batch_max_abs_difference:.2e}), decisions "
            f"{'identical' if report.decisions_equal else 'DIFFERENT'} ({report.keyframes_torch} key-frames)")


def export_command(checkpoint: str | Path, out_path: str | Path, threshold: float = LearnedConfig.threshold,
                   exporter: str = DEFAULT_EXPORTER) -> str:
    """Export and return a one-line summary (file, size, parity)."""
    path, report = export_policy_with_report(checkpoint, out_path, threshold=threshold, exporter=exporter)
    return f"{path} ({os.path.getsize(path) / 1024:.1f} KiB); {parity_summary(report)}"
