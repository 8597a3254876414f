"""Sweep scaling over local workers.

    python benchmarks/sweep.py [--seeds 2]

The `smoke` preset with four methods of unequal cost (`scratch` trains a CNN, `state` a small
MLP) and ``--seeds`` seeds: 8 runs by default, demos and encodings cached beforehand so that
every sweep only trains and evaluates. Measured side by side in one run:

1. one worker;
2. two workers, runs started in the sweep's order (seed by seed, longest first, a run never
   started while another run makes its encoding); goal: >= 1.8x one worker;
3. two workers, runs started as listed (the order before scheduling), for comparison;
4. the finished sweep started again: its cost as a fraction of the first (goal <= 5 %).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.bench import sweep  # noqa: E402

METHODS = ["scratch", "pocr/gt-effnet", "effnet", "state"]


def sweep_seconds(out: Path, workers: int, seeds: list[int]) -> float:
    start = time.perf_counter()
    sweep.run_sweep(
        sweep.resolve_preset("smoke", methods=METHODS, seeds=seeds), out, workers=workers, progress=False
    )
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    seeds = list(range(args.seeds))
    root = Path(tempfile.mkdtemp(prefix="pocr-bench-"))
    scheduled = sweep.run_order
    try:
        warm = root / "warm"
        sweep.run_sweep(sweep.resolve_preset("smoke", methods=METHODS, seeds=[99]), warm, progress=False)
        timings = {}
        for label, workers, order in (
            ("1 worker", 1, scheduled),
            ("2 workers, scheduled", 2, scheduled),
            ("2 workers, as listed", 2, lambda items, *_: items),
        ):
            out = root / label.replace(" ", "_").replace(",", "")
            shutil.copytree(warm, out, ignore=shutil.ignore_patterns("rows", "reports", "manifest.json"))
            sweep.run_order = order
            timings[label] = sweep_seconds(out, workers, seeds)
        sweep.run_order = scheduled
        again = sweep_seconds(root / "1_worker", 1, seeds)
    finally:
        sweep.run_order = scheduled
        shutil.rmtree(root, ignore_errors=True)
    runs = len(METHODS) * len(seeds)
    print(
        f"smoke sweep, {runs} runs ({', '.join(METHODS)} x {len(seeds)} seeds), demos and encodings cached:"
    )
    one = timings["1 worker"]
    for label, seconds in timings.items():
        goal = "   (goal >= 1.8x)" if label == "2 workers, scheduled" else ""
        print(f"  {label:22s}: {seconds:6.1f} s   speed-up {one / seconds:.2f}x{goal}")
    share = 100 * again / one
    print(
        f"  the same sweep again, all rows finished: {again:.2f} s = {share:.1f} % of the first (goal <= 5 %)"
    )


if __name__ == "__main__":
    main()
