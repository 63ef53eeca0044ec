"""``python -m training --config configs/train/policy.yaml --out DIR``: the same run as ``keyshot train``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from keyshot_torch.config import parse_overrides
from keyshot_torch.errors import KeyshotError
from keyshot_torch.files import TIMING_JSON

from .config import DEFAULT_CONFIG
from .run import train_command


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                     description="Train the learned key-frame policy (Lightning, on CPU) against the "
                                                 "geometric teacher, with DAgger; score it on held-out sequences.")
    parser.add_argument("--config", default=str(DEFAULT_CONFIG), help="training config (YAML)")
    parser.add_argument("--out", required=True, help="output folder (replaced if it exists)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set dagger.rounds=0 (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    try:
        metrics = train_command(args.config, args.out, not args.no_progress, parse_overrides(args.set))
    except KeyshotError as exc:
        print(f"python -m training: error: {exc}", file=sys.stderr)
        return 2
    pooled = metrics["test"]["pooled"]
    seconds = json.loads((Path(args.out) / TIMING_JSON).read_text())["seconds"]["total"]
    print(f"trained in {seconds:.0f} s; test key-frame F1 {pooled['f1']:.3f}, "
          f"count error {pooled['count_error']:+.1%} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
