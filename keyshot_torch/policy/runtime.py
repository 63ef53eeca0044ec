"""Running a trained policy: :class:`TorchPolicy` (a policy file from training) and :class:`OnnxPolicy`
(an exported ``.onnx``, run by onnxruntime) with the same call.

``step(features, state) -> (probability, state)`` takes the raw features of
:class:`~keyshot_torch.policy.features.PolicyFeatureExtractor` (``(F,)`` for one stream or ``(B, F)``) and the
recurrent state (None: the initial state) and returns the key-frame probability and the new state, as numpy.

Policy file (``policy.pt``, written by training; also embedded in its Lightning checkpoint under ``"policy"``): a
``torch.save`` mapping with ``format`` (:data:`BUNDLE_FORMAT`), ``version``, ``feature_names``, ``mean``, ``std``,
``hidden_size``, ``head_size``, ``state_dict`` (of :class:`KeyframePolicyNet`) and ``config_hash``.
ONNX metadata (:data:`METADATA_KEYS`): the same names, version, normalisation (JSON lists) and hash, plus
``state_size``. Both loaders check the contract at load time: feature names and version different from this
build's raise :class:`InputError` naming the file and the difference.
"""
from __future__ import annotations

import json
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import require
from ..errors import FormatError, InputError, ShapeError
from ..files import write_atomic
from .features import FEATURE_NAMES, POLICY_VERSION
from .model import KeyframePolicyNet, StreamingPolicy

BUNDLE_FORMAT = "keyshot-policy"
BUNDLE_KEYS = ("format", "version", "feature_names", "mean", "std", "hidden_size", "head_size", "state_dict",
               "config_hash")
META_FEATURE_NAMES = "keyshot.feature_names"
META_VERSION = "keyshot.policy_version"
META_MEAN = "keyshot.normalisation_mean"
META_STD = "keyshot.normalisation_std"
META_CONFIG_HASH = "keyshot.training_config_hash"
META_STATE_SIZE = "keyshot.state_size"
METADATA_KEYS = (META_FEATURE_NAMES, META_VERSION, META_MEAN, META_STD, META_CONFIG_HASH, META_STATE_SIZE)
INPUT_NAMES = ("features", "state")
OUTPUT_NAMES = ("probability", "state_out")


def check_contract(path: str | Path, feature_names, version) -> None:
    """Raise :class:`InputError` unless a policy file's feature names and version are this build's."""
    names = tuple(feature_names)
    if names != FEATURE_NAMES:
        missing = [n for n in FEATURE_NAMES if n not in names]
        extra = [n for n in names if n not in FEATURE_NAMES]
        detail = (f"missing {missing}" if missing else "") + ("; " if missing and extra else "") + \
                 (f"unknown {extra}" if extra else "")
        raise InputError(f"{path}: the policy was trained on other features than this build computes "
                         f"({detail or 'same names in another order'}); expected {list(FEATURE_NAMES)}")
    if str(version) != str(POLICY_VERSION):
        raise InputError(f"{path}: policy version {version} does not match this build's version {POLICY_VERSION}; "
                         "retrain or re-export the policy")


@dataclass(frozen=True)
class PolicyBundle:
    """A trained policy as plain values: the contract, the normalisation, the network's size and weights.

    Shape: mean, std ``(F,)`` float32.
    """

    feature_names: tuple[str, ...]
    version: int
    mean: np.ndarray
    std: np.ndarray
    hidden_size: int
    head_size: int
    state_dict: dict
    config_hash: str

    def to_dict(self) -> dict:
        return {"format": BUNDLE_FORMAT, "version": self.version, "feature_names": list(self.feature_names),
                "mean": torch.as_tensor(self.mean, dtype=torch.float32),
                "std": torch.as_tensor(self.std, dtype=torch.float32), "hidden_size": self.hidden_size,
                "head_size": self.head_size, "state_dict": self.state_dict, "config_hash": self.config_hash}

    @staticmethod
    def from_model(model: KeyframePolicyNet, mean, std, config_hash: str) -> "PolicyBundle":
        state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        head_size = model.head[0].out_features
        return PolicyBundle(FEATURE_NAMES, POLICY_VERSION, np.asarray(mean, np.float32), np.asarray(std, np.float32),
                            model.hidden_size, head_size, state, config_hash)

    def build(self) -> StreamingPolicy:
        """The deployable module (in eval mode)."""
        model = KeyframePolicyNet(len(self.feature_names), self.hidden_size, self.head_size)
        model.load_state_dict(self.state_dict)
        return StreamingPolicy(model, torch.as_tensor(self.mean), torch.as_tensor(self.std)).eval()


def save_bundle(bundle: PolicyBundle, path: str | Path) -> Path:
    """Write a policy file atomically (temporary name, then rename)."""
    return write_atomic(path, lambda tmp: torch.save(bundle.to_dict(), tmp))


def read_bundle(path: str | Path, check: bool = True) -> PolicyBundle:
    """Read a policy file or a training checkpoint that embeds one (key ``"policy"``).

    Raises:
        InputError: missing file; with ``check``, feature names or version other than this build's.
        FormatError: not a policy file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: policy file not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a foreign or damaged file, some with long texts
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        reason = f"{type(exc).__name__}: {lines[-1][:200]}" if lines else type(exc).__name__
        raise FormatError(path, f"not a policy file or checkpoint ({reason})") from None
    if isinstance(data, dict) and "policy" in data:
        data = data["policy"]
    if not isinstance(data, dict) or data.get("format") != BUNDLE_FORMAT:
        raise FormatError(path, f"not a policy file: expected a mapping with format {BUNDLE_FORMAT!r}")
    missing = [k for k in BUNDLE_KEYS if k not in data]
    if missing:
        raise FormatError(path, f"policy file lacks {', '.join(missing)}")
    if check:
        check_contract(path, data["feature_names"], data["version"])
    return PolicyBundle(tuple(data["feature_names"]), int(data["version"]), np.asarray(data["mean"], np.float32),
                        np.asarray(data["std"], np.float32), int(data["hidden_size"]), int(data["head_size"]),
                        data["state_dict"], str(data["config_hash"]))


def _batched(features, state, state_size: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(B, F)`` features and ``(B, H)`` state as float32, and whether the input was a single ``(F,)`` vector."""
    x = np.asarray(features, dtype=np.float32)
    single = x.ndim == 1
    if single:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != len(FEATURE_NAMES):
        raise ShapeError(f"policy step: features must be ({len(FEATURE_NAMES)},) or (B, {len(FEATURE_NAMES)}), "
                         f"got {np.shape(features)}")
    if state is None:
        h = np.zeros((len(x), state_size), dtype=np.float32)
    else:
        h = np.asarray(state, dtype=np.float32)
        h = h[None] if h.ndim == 1 else h
        if h.shape != (len(x), state_size):
            raise ShapeError(f"policy step: state must be ({state_size},) or ({len(x)}, {state_size}), "
                             f"got {np.shape(state)}")
    return x, h, single


def _unbatched(probability: np.ndarray, state: np.ndarray, single: bool):
    probability = np.asarray(probability, dtype=np.float32).reshape(-1)
    state = np.asarray(state, dtype=np.float32)
    return (float(probability[0]), state[0]) if single else (probability, state)


class _Policy(ABC):
    """What both runtimes share: the feature contract, the state and the step. A subclass sets ``state_size`` and
    runs one batch in :meth:`_run`."""

    feature_names = FEATURE_NAMES
    state_size: int

    def initial_state(self, batch: int | None = None) -> np.ndarray:
        """Shape: ``(H,)``, or ``(batch, H)``."""
        return np.zeros((self.state_size,) if batch is None else (batch, self.state_size), dtype=np.float32)

    def step(self, features, state=None):
        """One frame: ``(F,)`` -> ``(float, (H,))``, or ``(B, F)`` -> ``((B,), (B, H))``."""
        x, h, single = _batched(features, state, self.state_size)
        probability, h = self._run(x, h)
        return _unbatched(probability, h, single)

    @abstractmethod
    def _run(self, x: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shape: x ``(B, F)``, h ``(B, H)`` float32 -> probability ``(B,)``, state ``(B, H)``."""


class TorchPolicy(_Policy):
    """A policy run by torch. Build it from a :class:`StreamingPolicy` or load a policy file (:meth:`load`)."""

    def __init__(self, policy: StreamingPolicy):
        self.policy = policy.eval()
        self.state_size = policy.model.hidden_size

    @classmethod
    def load(cls, path: str | Path) -> "TorchPolicy":
        return cls(read_bundle(path).build())

    def _run(self, x: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            probability, state = self.policy(torch.from_numpy(x), torch.from_numpy(h))
        return probability.numpy(), state.numpy()


@dataclass(frozen=True)
class OnnxOptions:
    """The onnxruntime settings of :class:`OnnxPolicy`; the defaults are the one documented choice.

    Measured with ``benchmarks/bench_policy_latency.py --compare-options`` (all variants in one run, as ratios; see
    ``benchmarks/README.md``): for this graph (11 nodes, batch 1) the session options change the step by less than
    the run-to-run noise (threads 0/1/2, spinning on/off, optimisation disable/basic/extended/all, arena and memory
    pattern on/off, sequential/parallel all within a few per cent), because one intra-op thread means no thread pool:
    the step is onnxruntime's per-call and per-node overhead, not compute. What does matter is the graph (the lean
    export, see :func:`export.onnx.export_policy`) and the call: a bound step (``io_binding``: the batch-1 inputs and
    outputs preallocated once and bound with an ``IOBinding``, no per-call allocation, feed dict or name lookup) is
    about 0.6x of ``session.run`` with a feed dict.

    Chosen: one intra-op and one inter-op thread, sequential execution, no spinning (a spinning pool would take a
    core from the front end that runs beside the policy; with one thread there is no pool to spin), every graph
    optimisation, no CPU arena (the graph's few small intermediates come from malloc: about 0.95x of the arena's
    step in three runs), memory patterns on, ``io_binding`` on.

    Attributes:
        intra_op_threads: threads inside an operator (0: onnxruntime's choice, one per physical core).
        inter_op_threads: threads across operators (used only by the ``parallel`` mode).
        execution_mode: ``"sequential"`` or ``"parallel"``.
        graph_optimization: ``"disable"``, ``"basic"``, ``"extended"`` or ``"all"``.
        allow_spinning: let the intra-/inter-op pool threads spin while waiting for work.
        cpu_mem_arena, mem_pattern: onnxruntime's CPU arena allocator and memory-pattern planning.
        io_binding: run single ``(F,)`` steps through preallocated, bound buffers (batches use ``session.run``).
    """

    intra_op_threads: int = 1
    inter_op_threads: int = 1
    execution_mode: str = "sequential"
    graph_optimization: str = "all"
    allow_spinning: bool = False
    cpu_mem_arena: bool = False
    mem_pattern: bool = True
    io_binding: bool = True

    def __post_init__(self):
        require(self, self.execution_mode in EXECUTION_MODES, "execution_mode", f"one of {list(EXECUTION_MODES)}")
        require(self, self.graph_optimization in GRAPH_OPTIMIZATIONS, "graph_optimization",
                f"one of {list(GRAPH_OPTIMIZATIONS)}")
        for name in ("intra_op_threads", "inter_op_threads"):
            value = getattr(self, name)
            require(self, not isinstance(value, bool) and isinstance(value, int) and value >= 0, name,
                    "an integer >= 0")

    def session_options(self):
        """The ``onnxruntime.SessionOptions`` of these settings."""
        import onnxruntime  # imported here: it writes a cache under ~ when imported

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = self.intra_op_threads
        options.inter_op_num_threads = self.inter_op_threads
        options.execution_mode = getattr(onnxruntime.ExecutionMode, EXECUTION_MODES[self.execution_mode])
        options.graph_optimization_level = getattr(onnxruntime.GraphOptimizationLevel,
                                                   GRAPH_OPTIMIZATIONS[self.graph_optimization])
        spinning = "1" if self.allow_spinning else "0"
        options.add_session_config_entry("session.intra_op.allow_spinning", spinning)
        options.add_session_config_entry("session.inter_op.allow_spinning", spinning)
        options.enable_cpu_mem_arena = self.cpu_mem_arena
        options.enable_mem_pattern = self.mem_pattern
        return options


EXECUTION_MODES = {"sequential": "ORT_SEQUENTIAL", "parallel": "ORT_PARALLEL"}
GRAPH_OPTIMIZATIONS = {"disable": "ORT_DISABLE_ALL", "basic": "ORT_ENABLE_BASIC", "extended": "ORT_ENABLE_EXTENDED",
                       "all": "ORT_ENABLE_ALL"}


class OnnxPolicy(_Policy):
    """A policy run by onnxruntime from an exported ``.onnx`` (see :func:`export.onnx.export_policy`).

    Attributes from the metadata: ``feature_names``, ``version``, ``mean``, ``std``, ``config_hash``,
    ``state_size``. ``options`` (:class:`OnnxOptions`) are the session's settings.

    With ``options.io_binding`` a single step (``(F,)`` features, state None or ``(H,)``) is copied into buffers bound
    to the session once and read back from bound output buffers (a lock keeps concurrent steps of one instance
    apart); batches ``(B, F)`` go through ``session.run``. Both return fresh arrays.
    """

    def __init__(self, path: str | Path, options: OnnxOptions = OnnxOptions()):
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: ONNX policy file not found")
        import onnxruntime  # imported here: it writes a cache under ~ when imported

        self.options = options
        try:
            self.session = onnxruntime.InferenceSession(str(path), options.session_options(),
                                                        providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
            raise FormatError(path, f"not a readable ONNX model ({type(exc).__name__}: {exc})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        missing = [k for k in METADATA_KEYS if k not in meta]
        if missing:
            raise FormatError(path, f"ONNX metadata lacks {', '.join(missing)}: not exported by keyshot export")
        try:
            names = json.loads(meta[META_FEATURE_NAMES])
            self.mean = np.asarray(json.loads(meta[META_MEAN]), np.float32)
            self.std = np.asarray(json.loads(meta[META_STD]), np.float32)
            self.state_size = int(meta[META_STATE_SIZE])
        except (ValueError, TypeError) as exc:
            raise FormatError(path, f"unreadable ONNX metadata ({exc})") from None
        check_contract(path, names, meta[META_VERSION])
        inputs = [i.name for i in self.session.get_inputs()]
        outputs = [o.name for o in self.session.get_outputs()]
        if tuple(inputs) != INPUT_NAMES or tuple(outputs) != OUTPUT_NAMES:
            raise FormatError(path, f"expected inputs {list(INPUT_NAMES)} and outputs {list(OUTPUT_NAMES)}, "
                                    f"got {inputs} and {outputs}")
        if self.state_size < 1 or self.mean.shape != (len(FEATURE_NAMES),) or self.std.shape != self.mean.shape:
            raise FormatError(path, f"ONNX metadata: expected a state size >= 1 and {len(FEATURE_NAMES)} normalisation "
                                    f"values, got {self.state_size}, mean {self.mean.shape} and std {self.std.shape}")
        _check_io(path, self.session, self.state_size)
        self.path = path
        self.version = int(meta[META_VERSION])
        self.config_hash = meta[META_CONFIG_HASH]
        self._output_names = list(OUTPUT_NAMES)
        self._bound = _BoundStep(self.session, self.state_size) if options.io_binding else None

    @classmethod
    def load(cls, path: str | Path) -> "OnnxPolicy":
        return cls(path)

    def step(self, features, state=None):
        """One frame: ``(F,)`` -> ``(float, (H,))``, or ``(B, F)`` -> ``((B,), (B, H))``.

        A numpy ``(F,)`` step with a numpy ``(H,)`` state (or None) goes through the bound buffers unless another
        thread is using them; anything else (lists, batches, wrong shapes: their :class:`ShapeError`) through
        ``session.run``."""
        bound = self._bound
        if bound is not None:
            features_row, state_row, probability, state_out_row, run, binding, lock, features_shape, state_shape = \
                bound.fast
            if (type(features) is np.ndarray and features.shape == features_shape
                    and (state is None or (type(state) is np.ndarray and state.shape == state_shape))
                    and lock.acquire(False)):
                try:
                    features_row[:] = features
                    if state is None:
                        state_row.fill(0.0)
                    else:
                        state_row[:] = state
                    run(binding)
                    return probability.item(), state_out_row.copy()
                finally:
                    lock.release()
        return super().step(features, state)

    def _run(self, x: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        probability, state = self.session.run(self._output_names, {INPUT_NAMES[0]: x, INPUT_NAMES[1]: h})
        return probability, state


class _BoundStep:
    """The buffers of one stream's step through an ``IOBinding`` (:meth:`OnnxPolicy.step` runs it): ``features (1, F)``,
    ``state (1, H)``, ``probability (1,)`` and ``state_out (1, H)`` are numpy arrays allocated once and bound to the
    session as OrtValues over their memory, so a step is two copies in, one run, two copies out."""

    def __init__(self, session, state_size: int):
        import onnxruntime

        self.features_shape, self.state_shape = (len(FEATURE_NAMES),), (state_size,)
        self.session = session
        self.features = np.zeros((1, len(FEATURE_NAMES)), np.float32)
        self.state = np.zeros((1, state_size), np.float32)
        self.probability = np.zeros((1,), np.float32)
        self.state_out = np.zeros((1, state_size), np.float32)
        self.binding = session.io_binding()
        value = onnxruntime.OrtValue.ortvalue_from_numpy
        self._values = [value(a) for a in (self.features, self.state, self.probability, self.state_out)]
        self.binding.bind_ortvalue_input(INPUT_NAMES[0], self._values[0])
        self.binding.bind_ortvalue_input(INPUT_NAMES[1], self._values[1])
        self.binding.bind_ortvalue_output(OUTPUT_NAMES[0], self._values[2])
        self.binding.bind_ortvalue_output(OUTPUT_NAMES[1], self._values[3])
        self.features_row, self.state_row, self.state_out_row = self.features[0], self.state[0], self.state_out[0]
        self.run = session.run_with_iobinding
        self.lock = threading.Lock()
        # what OnnxPolicy.step reads, as one tuple (one attribute lookup per step)
        self.fast = (self.features_row, self.state_row, self.probability, self.state_out_row, self.run, self.binding,
                     self.lock, self.features_shape, self.state_shape)


def _check_io(path: Path, session, state_size: int) -> None:
    """Raise :class:`FormatError` unless the graph takes ``features (B, F)`` and ``state (B, H)`` float32 and
    returns ``probability (B,)`` and ``state_out (B, H)``, ``H`` the metadata's state size and ``B`` free: the
    declared shapes first, then a run on batches of 1 and 2."""
    expected = {"features": [len(FEATURE_NAMES)], "state": [state_size], "probability": [],
                "state_out": [state_size]}
    for arg in list(session.get_inputs()) + list(session.get_outputs()):
        want, shape = expected[arg.name], arg.shape
        if arg.type != "tensor(float)" or not isinstance(shape, list) or shape[1:] != want:
            raise FormatError(path, f"{arg.name}: expected a float tensor of shape [batch, {', '.join(map(str, want))}]"
                                    f" ({len(FEATURE_NAMES)} features, state size {state_size} in the metadata), "
                                    f"got {arg.type} of shape {shape}")
    for batch in (1, 2):
        feed = {INPUT_NAMES[0]: np.zeros((batch, len(FEATURE_NAMES)), np.float32),
                INPUT_NAMES[1]: np.zeros((batch, state_size), np.float32)}
        try:
            probability, state = session.run(list(OUTPUT_NAMES), feed)
        except Exception as exc:  # onnxruntime's own exception types (InvalidArgument, Fail, ...)
            detail = " ".join(str(exc).split())[:200]
            raise FormatError(path, f"the graph fails on a batch of {batch} ({type(exc).__name__}: {detail})") from None
        if np.shape(probability) != (batch,) or np.shape(state) != (batch, state_size):
            raise FormatError(path, f"on a batch of {batch} the graph returns probability {np.shape(probability)} "
                                    f"and state_out {np.shape(state)}, expected ({batch},) and ({batch}, {state_size})")


def load_policy(path: str | Path, runtime: str | None = None) -> TorchPolicy | OnnxPolicy:
    """Load a policy: ``runtime`` ``"onnx"`` or ``"torch"``, or None to choose by the file name (``.onnx``)."""
    path = Path(path)
    if runtime is None:
        runtime = "onnx" if path.suffix == ".onnx" else "torch"
    if runtime == "onnx":
        return OnnxPolicy(path)
    if runtime == "torch":
        return TorchPolicy.load(path)
    raise InputError(f"policy runtime: expected 'onnx' or 'torch', got {runtime!r}")
