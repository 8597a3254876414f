"""Training speed.

    python benchmarks/train.py [--steps 1000]

1. Gradient steps per second for each policy at batch 128, measured side by side: the harness's
   `train()` against a bare torch loop over the same model on the same preloaded tensors (the
   floor any harness can reach); goal: ratio >= 0.9. Inputs as in a `study` run on pick_up_cup:
   3 GT slots of a 1280-d EfficientNet-Lite0 embedding (reduced to 4 principal components inside
   the policy) + bbox + valid flag, a 1280-d flat feature, or 64² frames for the policies that
   learn from pixels (CNN width 8). On the CPU with the run's one thread, and on CUDA when there
   is a GPU.

2. How near the CNN policies' gradient steps are to this core's floor: the floating-point
   operations of one step (forward and backward, counted by torch's FlopCounterMode), the rate
   the bare loop reaches with them, and that rate against a plain 512 x 512 fp32 matrix product
   on the same core in the same run (the fastest thing the core does).

The sweep's scaling over workers is `benchmarks/sweep.py`.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode

from pocr_bench.config import ComputeConfig, PolicyConfig, RunConfig, TrainConfig, WhatConfig  # noqa: E402
from pocr_bench.learn.policies import POLICIES, build_policy  # noqa: E402
from pocr_bench.learn.train import (  # noqa: E402
    TrainingFrames,
    drawn_frames,
    encode_actions,
    keyframe_loss,
    parameter_groups,
    sequences,
    train,
)

WIDTH = 8  # the study's CNN width
SLOTS = 3  # GT slots on pick_up_cup
EMBEDDING = 1280  # EfficientNet-Lite0
PCA_DIMS = 4  # the default reduction
PIXEL_POLICIES = ("scratch_flat", "scratch_slots", "vima")


def example_inputs(kind: str, frames: int = 913) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    inputs = {"proprio": rng.normal(size=(frames, 2)).astype(np.float32)}
    if kind == "flat_mlp":
        inputs["features"] = rng.normal(size=(frames, EMBEDDING)).astype(np.float32)
        return inputs
    if kind == "scratch_flat":
        inputs["rgb"] = rng.integers(0, 255, (frames, 64, 64, 3), dtype=np.uint8)
        return inputs
    embedding = EMBEDDING if kind in ("slot_mlp", "slot_attention", "rnn") else 0
    inputs["slots"] = np.concatenate(
        [rng.normal(size=(frames, SLOTS, embedding + 4)), np.ones((frames, SLOTS, 1))], axis=-1
    ).astype(np.float32)
    if kind == "scratch_slots":
        inputs["rgb"] = rng.integers(0, 255, (frames, 64, 64, 3), dtype=np.uint8)
        inputs["masks"] = np.zeros((frames, SLOTS, 64, 64), dtype=bool)
        inputs["masks"][:, :, 10:40, 10:40] = True
    if kind == "vima":
        inputs["crops"] = rng.integers(1, 255, (frames, SLOTS, 32, 32, 3), dtype=np.uint8)
    return inputs


def _problem(kind: str):
    inputs = example_inputs(kind)
    frames = len(inputs["proprio"])
    rng = np.random.default_rng(1)
    actions = np.hstack(
        [
            rng.uniform(0.3, 0.6, (frames, 3)),
            np.tile([0.0, 0, 0, 1.0], (frames, 1)),
            rng.integers(0, 2, (frames, 1)),
        ]
    )
    episodes, is_keyframe = np.arange(frames) // 9, np.arange(frames) % 9 >= 4  # 9-frame episodes, as stored
    frozen = EMBEDDING if kind in ("slot_mlp", "slot_attention", "rnn", "flat_mlp") else 0
    return inputs, actions, episodes, is_keyframe, frozen


def harness_rate(kind: str, steps: int, device: str) -> float:
    inputs, actions, episodes, is_keyframe, frozen = _problem(kind)
    frames = TrainingFrames(inputs, actions, episodes, is_keyframe)
    config = RunConfig(
        train=TrainConfig(steps=steps),
        policy=PolicyConfig(scratch_image_size=64, scratch_width=WIDTH),
        what=WhatConfig(pca_dims=PCA_DIMS),
        compute=ComputeConfig(device=device),
    )
    train(kind, frames, replace(config, train=TrainConfig(steps=5)), frozen_dim=frozen)  # warm-up
    _, result = train(kind, frames, config, frozen_dim=frozen)
    return steps / result.seconds


def bare_rate(kind: str, steps: int, device: str) -> float:
    """The floor: the same model and optimiser, batches indexed from tensors already on the device."""
    inputs, actions, episodes, is_keyframe, frozen = _problem(kind)
    torch.manual_seed(0)
    model = build_policy(
        kind, inputs, PolicyConfig(scratch_image_size=64, scratch_width=WIDTH), frozen, PCA_DIMS
    ).to(device)
    config = TrainConfig()
    optimiser = torch.optim.AdamW(parameter_groups(model, config.weight_decay), lr=config.learning_rate)
    tensors = {k: torch.from_numpy(v).to(device) for k, v in inputs.items()}
    y = torch.from_numpy(encode_actions(actions)).to(device)
    index = torch.from_numpy(
        sequences(episodes, is_keyframe) if model.recurrent else np.arange(len(y))[:, None]
    ).to(device)

    def step():
        rows = index[torch.randint(len(index), (128,), device=device)]
        frames = drawn_frames(rows, model.recurrent)
        loss = keyframe_loss(
            model({k: v[frames] for k, v in tensors.items()}), y[frames], rows, model.recurrent
        )
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    for _ in range(5):
        step()
    _sync(device)
    start = time.perf_counter()
    for _ in range(steps):
        step()
    _sync(device)
    return steps / (time.perf_counter() - start)


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def training_table(steps: int, device: str) -> None:
    print(
        f"gradient steps per second (batch 128, {device}{', 1 thread' if device == 'cpu' else ''}): "
        "harness train() vs a bare torch loop"
    )
    print(f"  {'policy':15s} {'harness':>9s} {'bare':>9s} {'ratio':>6s}   (goal ratio >= 0.9)")
    for kind in POLICIES.names():
        n = steps // 10 if kind in PIXEL_POLICIES and device == "cpu" else steps
        # Alternate the two, twice each, and keep each one's best: a shared machine's noise hits both.
        harness = max(harness_rate(kind, n, device) for _ in range(2))
        bare = max(bare_rate(kind, n, device) for _ in range(2))
        print(f"  {kind:15s} {harness:9.1f} {bare:9.1f} {harness / bare:6.2f}")


def step_flops(kind: str) -> float:
    """Floating-point operations of one gradient step of ``kind`` at batch 128 (forward + backward)."""
    inputs, actions, episodes, is_keyframe, frozen = _problem(kind)
    model = build_policy(
        kind, inputs, PolicyConfig(scratch_image_size=64, scratch_width=WIDTH), frozen, PCA_DIMS
    )
    batch = model.pixels({k: torch.from_numpy(v[:128]) for k, v in inputs.items()})
    y = torch.from_numpy(encode_actions(actions[:128]))
    with FlopCounterMode(display=False) as counter:
        (model.predict_pixels(batch) - y).pow(2).mean().backward()
    return float(counter.get_total_flops())


def matmul_rate(size: int = 512, repeats: int = 50) -> float:
    """FLOP/s of a size x size fp32 matrix product on this thread."""
    a, b = torch.rand(size, size), torch.rand(size, size)
    for _ in range(3):
        a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * size**3 * repeats / (time.perf_counter() - start)


def floor_table(steps: int) -> None:
    peak = max(matmul_rate() for _ in range(3))
    print(
        f"\nthe CNN policies against this core's floor (cpu, 1 thread; a 512² matmul: {peak / 1e9:.1f} GFLOP/s)"
    )
    print(f"  {'policy':15s} {'GFLOP/step':>10s} {'steps/s':>8s} {'GFLOP/s':>8s} {'of matmul':>9s}")
    for kind in PIXEL_POLICIES:
        flops = step_flops(kind)
        rate = max(bare_rate(kind, steps // 10, "cpu") for _ in range(2))
        print(
            f"  {kind:15s} {flops / 1e9:10.3f} {rate:8.1f} {flops * rate / 1e9:8.1f} {flops * rate / peak:9.2f}"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as every run does (compute.threads)
    training_table(args.steps, "cpu")
    floor_table(args.steps)
    if torch.cuda.is_available():
        training_table(args.steps, "cuda")
    else:
        print("no GPU available here: CUDA figures not measured")


if __name__ == "__main__":
    main()
