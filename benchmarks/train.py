"""Training and runner speed.

    python benchmarks/train.py [--steps 300]

1. Gradient steps per second for each policy at batch 128: on cached inputs (10 slots of
   EfficientNet-Lite0 embeddings + bounding box + valid flag, or a 1280-d flat feature), and on
   64² frames for the policies that learn from pixels (CNN width 8, as in the `default` preset) (3 of 10 slots valid, as with GT masks on
   pick_up_cup).
2. The `smoke` preset's sweep with 1 and with 2 local workers on four runs (goal ≥ 1.7×).
3. A finished sweep started again: its cost as a fraction of the first run (goal ≤ 5 %).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.policies import POLICIES  # noqa: E402
from pocr_bench.sweep import run_sweep  # noqa: E402
from pocr_bench.train import TrainConfig, train  # noqa: E402


WIDTH = 8  # the `default` preset's CNN width


def example_inputs(kind: str, frames: int = 512) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    inputs = {"proprio": rng.normal(size=(frames, 9)).astype(np.float32)}
    if kind == "flat_mlp":
        inputs["features"] = rng.normal(size=(frames, 1280)).astype(np.float32)
        return inputs
    if kind == "scratch_flat":
        inputs["rgb"] = rng.integers(0, 255, (frames, 64, 64, 3), dtype=np.uint8)
        return inputs
    embedding = 1280 if kind in ("slot_mlp", "slot_attention", "rnn") else 0
    inputs["slots"] = rng.normal(size=(frames, 10, embedding + 5)).astype(np.float32)
    if kind == "scratch_slots":
        inputs["rgb"] = rng.integers(0, 255, (frames, 64, 64, 3), dtype=np.uint8)
        inputs["masks"] = np.zeros((frames, 10, 64, 64), dtype=bool)
        inputs["masks"][:, :3, 10:40, 10:40] = True
    if kind == "vima":
        inputs["crops"] = np.zeros((frames, 10, 32, 32, 3), dtype=np.uint8)
        inputs["crops"][:, :3] = rng.integers(1, 255, (frames, 3, 32, 32, 3))
    return inputs


def steps_per_second(kind: str, steps: int) -> float:
    inputs = example_inputs(kind)
    frames = len(inputs["proprio"])
    rng = np.random.default_rng(1)
    actions = np.hstack([rng.uniform(0.3, 0.6, (frames, 3)), np.tile([1.0, 0, 0, 0], (frames, 1)), rng.integers(0, 2, (frames, 1))])
    episodes, is_keyframe = np.arange(frames) // 8, np.arange(frames) % 8 >= 4  # 8-frame episodes for BC-RNN
    config = TrainConfig(steps=steps, scratch_image_size=64, scratch_width=WIDTH)
    train(kind, inputs, actions, replace(config, steps=5), episodes=episodes, is_keyframe=is_keyframe)  # warm-up
    _, result = train(kind, inputs, actions, config, episodes=episodes, is_keyframe=is_keyframe)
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
    for kind in POLICIES:
        print(f"  {kind:15s} {steps_per_second(kind, args.steps if kind in ('slot_mlp', 'slot_attention', 'flat_mlp', 'rnn') else args.steps // 10):8.1f}")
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
