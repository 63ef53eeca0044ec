"""``python -m export CHECKPOINT --out FILE.onnx``: the same as ``keyshot export``."""
from __future__ import annotations

import argparse
import sys

from keyshot_torch.errors import KeyshotError
from keyshot_torch.selectors.learned import LearnedConfig

from .onnx import DEFAULT_EXPORTER, EXPORTERS, export_command


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                     description="Export a trained policy to ONNX (with its feature contract in the "
                                                 "metadata) and check onnxruntime against torch.")
    parser.add_argument("checkpoint", help="policy.pt or checkpoints/last.ckpt of a training run")
    parser.add_argument("--out", required=True, help="the .onnx file to write")
    parser.add_argument("--threshold", type=float, default=LearnedConfig.threshold, help="decision threshold of the parity check")
    parser.add_argument("--exporter", choices=EXPORTERS, default=DEFAULT_EXPORTER,
                        help="lean: the one-step graph written from the weights (fastest, smallest); dynamo or "
                             "torchscript: torch's tracing exporters")
    args = parser.parse_args(argv)
    try:
        print(export_command(args.checkpoint, args.out, args.threshold, exporter=args.exporter))
    except KeyshotError as exc:
        print(f"python -m export: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
