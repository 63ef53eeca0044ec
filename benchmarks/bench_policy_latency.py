"""Per-frame cost of the learned policy (features + one ONNX step in onnxruntime) against the geometric teacher's.

In one run, on one thread, over the same synthetic hand-held sequence (oracle observations, about 750 tracked
points per frame, built without rendering images by :func:`training.datamodule.simulate_sequence`):

* ONNX single-step latency: ``OnnxPolicy.step`` on one feature vector (batch 1) with the recurrent state, median
  over ``--steps`` (1000) calls, and the bare onnxruntime call inside it (``run_with_iobinding`` with the default
  options, see :func:`bare_call`); the same step in torch;
* the policy's feature extraction per frame (2D tracks + IMU);
* the ``.onnx`` file size;
* the teacher: ``GeometricSelector.process`` per frame, plus the upkeep of the map it needs that the student does
  not: surface normals of the frame's points by local plane fits (:func:`keyshot_torch.tracking.normals.
  estimate_normals`, the stereo front end's normal estimator; skipped when that module is unavailable). The 3D
  points themselves (stereo matching, triangulation) are not counted, so the teacher's cost is a lower bound.

``--compare-options`` adds, in the same run and interleaved round by round (the machine is shared), the step of
every graph and session setting as a ratio against the runtime before issue 19 (the dynamo graph through
``session.run`` with onnxruntime's default spinning): the three exporters (``lean``, ``dynamo``, ``torchscript``)
and, on the lean graph, each :class:`~keyshot_torch.policy.runtime.OnnxOptions` field changed alone, each with
``OnnxPolicy.step`` and the bare call inside it (``session.run`` on a prebuilt feed, or ``run_with_iobinding``).

Without ``--policy`` a seeded, untrained network of the default size is exported (its latency is that of any
trained one). The torch step is timed when a ``policy.pt`` lies beside the ``.onnx``. The machine is shared:
compare the ratios, not the absolute times.

Run: ``.venv/bin/python benchmarks/bench_policy_latency.py [--policy FILE.onnx] [--frames 200] [--steps 1000]
[--compare-options] [--rounds 20] [--json]``
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from keyshot_torch.config import load_config  # noqa: E402
from keyshot_torch.policy.features import FEATURE_NAMES, PolicyFeatureExtractor  # noqa: E402
from keyshot_torch.policy.model import KeyframePolicyNet  # noqa: E402
from keyshot_torch.policy.runtime import OnnxOptions, OnnxPolicy, PolicyBundle, TorchPolicy, save_bundle  # noqa: E402
from keyshot_torch.selectors.geometric import GeometricSelector  # noqa: E402
from keyshot_torch.synth.config import SynthConfig  # noqa: E402


def per_call_ms(function, calls: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean time of ``calls`` calls, in ms."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(calls):
            function(i)
        samples.append((time.perf_counter() - start) / calls * 1e3)
    return statistics.median(samples)


def step_median_ms(step, features: np.ndarray, state: np.ndarray, steps: int) -> float:
    """Median single-step latency over ``steps`` calls (each timed alone), in ms."""
    times = np.empty(steps)
    for i in range(steps):
        x = features[i % len(features)]
        start = time.perf_counter()
        _, state = step(x, state)
        times[i] = time.perf_counter() - start
    return float(np.median(times) * 1e3)


def untrained_policy(folder: Path) -> Path:
    from export.onnx import export_policy

    torch.manual_seed(0)
    model = KeyframePolicyNet()
    bundle = PolicyBundle.from_model(model, np.zeros(len(FEATURE_NAMES)), np.ones(len(FEATURE_NAMES)), "untrained")
    return export_policy(save_bundle(bundle, folder / "policy.pt"), folder / "policy.onnx")


BEFORE = "before: dynamo graph, session.run"  # the runtime before issue 19, the reference of the ratios


def option_variants(policy_file: Path, folder: Path) -> dict[str, tuple[Path, OnnxOptions]]:
    """The graphs and session settings compared by ``--compare-options``: name -> (.onnx, options)."""
    from export.onnx import EXPORTERS, export_policy

    graphs = {exporter: export_policy(policy_file, folder / f"{exporter}.onnx", exporter=exporter)
              for exporter in EXPORTERS}
    default = OnnxOptions()
    unbound = OnnxOptions(io_binding=False)
    return {
        BEFORE: (graphs["dynamo"], OnnxOptions(io_binding=False, allow_spinning=True)),
        "torchscript graph, session.run": (graphs["torchscript"], unbound),
        "lean graph, session.run": (graphs["lean"], unbound),
        "lean graph, io_binding (default)": (graphs["lean"], default),
        "dynamo graph, io_binding": (graphs["dynamo"], default),
        "  lean + intra_op_threads=0 (ort default)": (graphs["lean"], OnnxOptions(intra_op_threads=0)),
        "  lean + intra_op_threads=2": (graphs["lean"], OnnxOptions(intra_op_threads=2)),
        "  lean + intra 2 + allow_spinning": (graphs["lean"], OnnxOptions(intra_op_threads=2, allow_spinning=True)),
        "  lean + allow_spinning": (graphs["lean"], OnnxOptions(allow_spinning=True)),
        "  lean + execution_mode=parallel": (graphs["lean"], OnnxOptions(execution_mode="parallel")),
        "  lean + graph_optimization=extended": (graphs["lean"], OnnxOptions(graph_optimization="extended")),
        "  lean + graph_optimization=basic": (graphs["lean"], OnnxOptions(graph_optimization="basic")),
        "  lean + graph_optimization=disable": (graphs["lean"], OnnxOptions(graph_optimization="disable")),
        "  lean + cpu_mem_arena on": (graphs["lean"], OnnxOptions(cpu_mem_arena=True)),
        "  lean + mem_pattern off": (graphs["lean"], OnnxOptions(mem_pattern=False)),
    }


def bare_call(policy: OnnxPolicy, features: np.ndarray):
    """The onnxruntime call inside ``policy.step``, without the wrapper: ``run_with_iobinding`` on the bound buffers,
    or ``session.run`` on a prebuilt feed with the output names built once."""
    bound = policy._bound
    if bound is not None:
        bound.features[0], bound.state[0] = features[0], 0.0
        return lambda x, s: (None, policy.session.run_with_iobinding(bound.binding))
    feeds = {"features": features[:1], "state": policy.initial_state(1)}
    names = ["probability", "state_out"]
    return lambda x, s: (None, policy.session.run(names, feeds))


def compare_options(policy_file: Path, features: np.ndarray, steps: int, rounds: int) -> dict[str, dict]:
    """Median step and bare-call latency (ms) of every variant of :func:`option_variants`, measured in ``rounds``
    interleaved rounds of ``steps // rounds`` calls each, and their ratios against :data:`BEFORE`."""
    with tempfile.TemporaryDirectory() as folder:
        variants = option_variants(policy_file, Path(folder))
        policies = {name: OnnxPolicy(path, options) for name, (path, options) in variants.items()}
        sizes = {name: os.path.getsize(path) for name, (path, _) in variants.items()}
    calls = max(1, steps // rounds)
    times = {name: {"step": [], "call": []} for name in policies}
    for name, policy in policies.items():  # warm-up
        step_median_ms(policy.step, features, policy.initial_state(), calls)
    for _ in range(rounds):
        for name, policy in policies.items():
            times[name]["step"].append(step_median_ms(policy.step, features, policy.initial_state(), calls))
            times[name]["call"].append(step_median_ms(bare_call(policy, features), features, None, calls))
    result = {}
    for name in policies:
        step, call = statistics.median(times[name]["step"]), statistics.median(times[name]["call"])
        result[name] = {"step_ms_median": step, "call_ms_median": call, "file_bytes": sizes[name]}
    for name in policies:
        result[name]["step_over_before"] = result[name]["step_ms_median"] / result[BEFORE]["step_ms_median"]
        result[name]["call_over_before"] = result[name]["call_ms_median"] / result[BEFORE]["call_ms_median"]
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", help="an exported .onnx (default: an untrained network of the default size)")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--compare-options", action="store_true",
                        help="also time every exporter and session setting in this run, as ratios to the old runtime")
    parser.add_argument("--rounds", type=int, default=20, help="interleaved rounds of --compare-options")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    from training.datamodule import simulate_sequence

    synth = load_config(SynthConfig, ROOT / "configs/synth/handheld.yaml", frames=args.frames)
    observations = simulate_sequence("bench", synth, depth_scale=4).observations()
    with tempfile.TemporaryDirectory() as folder:
        policy_path = Path(args.policy) if args.policy else untrained_policy(Path(folder))
        onnx_policy = OnnxPolicy(policy_path)
        size_bytes = os.path.getsize(policy_path)

        extractor = PolicyFeatureExtractor()
        features = np.zeros((len(observations), len(FEATURE_NAMES)), np.float32)

        def extract(i: int) -> None:
            if i == 0:
                extractor.reset()
            features[i] = extractor.step(observations[i])
            if i % 10 == 0:
                extractor.mark_keyframe()

        features_ms = per_call_ms(extract, len(observations))
        state = onnx_policy.initial_state()
        onnx_ms = step_median_ms(onnx_policy.step, features, state, args.steps)
        session_ms = step_median_ms(bare_call(onnx_policy, features), features, state, args.steps)
        policy_file = policy_path.with_name("policy.pt")  # the training run's policy file beside the .onnx
        torch_policy = TorchPolicy.load(policy_file) if policy_file.is_file() else None
        torch_ms = step_median_ms(torch_policy.step, features, state, args.steps) if torch_policy else float("nan")
        if args.compare_options and not policy_file.is_file():
            parser.error(f"--compare-options re-exports the policy: it needs {policy_file} beside the .onnx")
        options = compare_options(policy_file, features, args.steps, args.rounds) if args.compare_options else None

    teacher = GeometricSelector()

    def teach(i: int) -> None:
        if i == 0:
            teacher.reset()
        teacher.process(observations[i])

    teacher_ms = per_call_ms(teach, len(observations))
    normals_ms = float("nan")
    try:
        from keyshot_torch.tracking.normals import estimate_normals
    except ImportError:
        estimate_normals = None
    if estimate_normals is not None:
        cam_points = []
        for o in observations:
            R, c = o.T_world_cam[:3, :3], o.T_world_cam[:3, 3]
            cam_points.append((o.positions_xyz - c) @ R)
        normals_ms = per_call_ms(lambda i: estimate_normals(observations[i].uv, cam_points[i]), len(observations), 3)

    student_ms = features_ms + onnx_ms
    teacher_total_ms = teacher_ms + (0.0 if np.isnan(normals_ms) else normals_ms)
    result = {
        "frames": len(observations), "points_per_frame": float(np.mean([o.num_points for o in observations])),
        "onnx_step_ms_median": onnx_ms, "onnx_session_run_ms_median": session_ms, "torch_step_ms_median": torch_ms,
        "features_ms_per_frame": features_ms, "onnx_file_bytes": size_bytes,
        "teacher_process_ms_per_frame": teacher_ms, "teacher_normals_ms_per_frame": normals_ms,
        "student_ms_per_frame": student_ms, "teacher_ms_per_frame": teacher_total_ms,
        "student_over_teacher": student_ms / teacher_total_ms, "features_over_teacher": features_ms / teacher_total_ms,
        "load_average_1min": os.getloadavg()[0],
    }
    if options is not None:
        result["options"] = options
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"policy {policy_path.name}: {size_bytes / 1024:.1f} KiB; {result['points_per_frame']:.0f} points/frame")
        print(f"  ONNX step (batch 1)      {onnx_ms * 1e3:8.1f} us median of {args.steps} "
              f"(its onnxruntime call alone {session_ms * 1e3:.1f} us; torch step {torch_ms * 1e3:.1f} us)")
        print(f"  policy features          {features_ms * 1e3:8.1f} us per frame")
        print(f"  student per frame        {student_ms * 1e3:8.1f} us")
        print(f"  teacher process          {teacher_ms * 1e3:8.1f} us per frame")
        print(f"  teacher map normals      {normals_ms * 1e3:8.1f} us per frame")
        print(f"  teacher per frame        {teacher_total_ms * 1e3:8.1f} us   (student / teacher = "
              f"{result['student_over_teacher']:.3f}; features alone {result['features_over_teacher']:.3f})")
        print(f"  load average (1 min)     {result['load_average_1min']:8.2f} on {os.cpu_count()} CPUs")
        if options is not None:
            print(f"  graphs and session options, {args.rounds} interleaved rounds (ratios to the first row):")
            print(f"    {'variant':44s} {'step us':>8s} {'ratio':>6s} {'call us':>8s} {'ratio':>6s} {'KiB':>6s}")
            for name, row in options.items():
                print(f"    {name:44s} {row['step_ms_median'] * 1e3:8.1f} {row['step_over_before']:6.2f} "
                      f"{row['call_ms_median'] * 1e3:8.1f} {row['call_over_before']:6.2f} "
                      f"{row['file_bytes'] / 1024:6.1f}")
    return result


if __name__ == "__main__":
    main()
