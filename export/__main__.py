"""``python -m export CHECKPOINT --out FILE.onnx`` (also ``keyshot export``): export the policy, check parity."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from keyshot_torch.errors import KeyshotError

from .onnx import export_policy_with_report, parity_summary


def export_command(checkpoint: str | Path, out_path: str | Path, threshold: float = 0.5, dynamo: bool = True) -> str:
    """Export and return a one-line summary (file, size, parity)."""
    path, report = export_policy_with_report(checkpoint, out_path, threshold=threshold, dynamo=dynamo)
    return f"{path} ({os.path.getsize(path) / 1024:.1f} KiB); {parity_summary(report)}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                     description="Export a trained policy to ONNX (with its feature contract in the "
                                                 "metadata) and check onnxruntime against torch.")
    parser.add_argument("checkpoint", help="policy.pt or checkpoints/last.ckpt of a training run")
    parser.add_argument("--out", required=True, help="the .onnx file to write")
    parser.add_argument("--threshold", type=float, default=0.5, help="decision threshold of the parity check")
    parser.add_argument("--legacy", action="store_true", help="use the TorchScript exporter instead of dynamo")
    args = parser.parse_args(argv)
    try:
        print(export_command(args.checkpoint, args.out, args.threshold, dynamo=not args.legacy))
    except KeyshotError as exc:
        print(f"python -m export: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
