"""Training and runner speed.

    python benchmarks/train.py [--steps 300]

1. Gradient steps per second on cached inputs for each policy (10 slots of EfficientNet-Lite0
   embeddings + bounding box + valid flag, or a 1280-d flat feature; batch 128).
2. The `smoke` preset's sweep with 1 and with 2 local workers on four runs (goal ≥ 1.7×).
3. A finished sweep started again: its cost as a fraction of the first run (goal ≤ 5 %).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.sweep import run_sweep  # noqa: E402
from pocr_bench.train import TrainConfig, train  # noqa: E402


def steps_per_second(kind: str, shape: tuple[int, ...], steps: int) -> float:
    rng = np.random.default_rng(0)
    inputs = rng.normal(size=(512, *shape)).astype(np.float32)
    proprio = rng.normal(size=(512, 8)).astype(np.float32)
    actions = np.hstack([rng.uniform(0.3, 0.6, (512, 3)), np.tile([1.0, 0, 0, 0], (512, 1)), rng.integers(0, 2, (512, 1))])
    train(kind, inputs, proprio, actions, TrainConfig(steps=10))  # warm-up
    _, result = train(kind, inputs, proprio, actions, TrainConfig(steps=steps))
    return steps / result.seconds


def sweep_seconds(out: Path, workers: int) -> float:
    start = time.perf_counter()
    run_sweep("smoke", methods=["pocr/gt-effnet", "effnet"], seeds=[0, 1], out=out, workers=workers, progress=False)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    print("gradient steps per second (batch 128, CPU):")
    for kind, shape in [("slot_mlp", (10, 1285)), ("slot_attention", (10, 1285)), ("flat_mlp", (1280,))]:
        print(f"  {kind:15s} {steps_per_second(kind, shape, args.steps):8.1f}")
    root = Path(tempfile.mkdtemp(prefix="pocr-bench-"))
    try:
        # Demos and encodings are cached per run folder: warm a shared copy so both sweeps only train and evaluate.
        warm = root / "warm"
        run_sweep("smoke", methods=["pocr/gt-effnet", "effnet"], seeds=[9], out=warm, progress=False)
        timings = {}
        for workers in (1, 2):
            out = root / f"w{workers}"
            shutil.copytree(warm, out, ignore=shutil.ignore_patterns("rows", "reports"))
            timings[workers] = sweep_seconds(out, workers)
        again = sweep_seconds(root / "w1", 1)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print("smoke sweep, 4 runs (2 methods x 2 seeds), demos and encodings cached:")
    print(f"  1 worker : {timings[1]:6.1f} s")
    print(f"  2 workers: {timings[2]:6.1f} s   speed-up {timings[1] / timings[2]:.2f}x (goal >= 1.7x)")
    print(f"  the same sweep again, all rows finished: {again:.2f} s = {100 * again / timings[1]:.1f} % of the first (goal <= 5 %)")


if __name__ == "__main__":
    main()
