"""Time the per-cell histograms of one 512x384 frame pair, 32x24 cells, 16 bins.

(a) kornia.enhance.histogram (Gaussian kernel, bandwidth = one bin width) on the image unfolded into cells;
(b) keyshot_torch's differentiable soft histogram, forward and forward + backward;
(c) the hard fast path.
Times are medians of repeats in one run, in blocks that take turns; compare the ratios, not the absolute numbers (shared machine).

    .venv/bin/python benchmarks/bench_histogram.py [--rounds 5] [--repeats 10] [--threads N]
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from kornia.enhance import histogram as kornia_histogram

from keyshot_torch.appearance.histogram import grid_hard_histogram, grid_soft_histogram

WIDTH, HEIGHT, COLUMNS, ROWS, BINS = 512, 384, 32, 24, 16


def median_ms(fns: dict, rounds: int, repeats: int) -> dict:
    """Median milliseconds per function over ``rounds`` blocks of ``repeats`` calls each.

    The functions take turns block by block: a block keeps one function's memory pattern warm (as in a
    real frame loop), the turns spread the load of other processes on a shared machine over all of them.
    """
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            fn()  # warm-up after the other functions ran
            for _ in range(repeats):
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    return {name: 1e3 * statistics.median(t) for name, t in times.items()}


def cells(images: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) -> (B * rows * columns, pixels per cell), row-major cells."""
    batch = images.shape[0]
    ch, cw = HEIGHT // ROWS, WIDTH // COLUMNS
    return images.reshape(batch, ROWS, ch, COLUMNS, cw).permute(0, 1, 3, 2, 4).reshape(-1, ch * cw)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=10, help="calls per function per round")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    generator = torch.Generator().manual_seed(0)
    pair = torch.rand(2, 1, HEIGHT, WIDTH, generator=generator)   # previous (warped) and current
    centres = (torch.arange(BINS) + 0.5) / BINS
    bandwidth = torch.tensor(1.0 / BINS)

    def kornia_forward():
        return kornia_histogram(cells(pair), centres, bandwidth)

    pair_grad = pair.clone().requires_grad_()

    def kornia_backward():
        kornia_histogram(cells(pair_grad), centres, bandwidth).sum().backward()

    def soft_forward():
        return grid_soft_histogram(pair, (COLUMNS, ROWS), BINS)

    def soft_backward():
        # a non-constant loss: the sum of a normalised histogram has zero gradient
        (grid_soft_histogram(pair_grad, (COLUMNS, ROWS), BINS) ** 2).sum().backward()

    def hard():
        return grid_hard_histogram(pair, (COLUMNS, ROWS), BINS)

    assert kornia_forward().shape == (2 * ROWS * COLUMNS, BINS)
    timings = median_ms({
        "(a) kornia.enhance.histogram, forward": kornia_forward,
        "(a) kornia.enhance.histogram, forward+backward": kornia_backward,
        "(b) grid_soft_histogram, forward": soft_forward,
        "(b) grid_soft_histogram, forward+backward": soft_backward,
        "(c) grid_hard_histogram": hard,
    }, args.rounds, args.repeats)
    print(f"one {WIDTH}x{HEIGHT} frame pair, {COLUMNS}x{ROWS} cells, {BINS} bins, "
          f"torch threads {torch.get_num_threads()}, median of {args.rounds} x {args.repeats} calls")
    for name, ms in timings.items():
        print(f"  {name:<50s} {ms:8.2f} ms")
    a_fwd, a_bwd, b_fwd, b_bwd, c = timings.values()
    print(f"  ratio (a)/(b) forward           {a_fwd / b_fwd:6.1f}x")
    print(f"  ratio (a)/(b) forward+backward  {a_bwd / b_bwd:6.1f}x")
    print(f"  ratio (a) forward / (b) forward+backward {a_fwd / b_bwd:6.1f}x")
    print(f"  ratio (b)/(c) forward           {b_fwd / c:6.1f}x")


if __name__ == "__main__":
    main()
