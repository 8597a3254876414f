"""Scratch's training loss by seed, under its He initialisation and under PyTorch's default one.

    python benchmarks/scratch_init.py RUN_FOLDER [--task pick_up_cup] [--seeds 0 1 2]

Trains the flat ``scratch`` policy as the study does (its preset's configuration, 100 demos,
3000 steps; no rollouts) on ``RUN_FOLDER``'s demos, once with :class:`ScratchCNN` as it is
(He-initialised convolutions, LeakyReLU 0.02, as C2F-ARM's blocks) and once with the default
initialisation and ReLU it had before, and prints the mean loss over steps 401–500, 1401–1500
and the last 100, with the embedding's spread across frames at initialisation: the mean over
its dimensions of the standard deviation over 512 training frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from pocr_bench.bench.methods import get_method  # noqa: E402
from pocr_bench.bench.presets import PRESETS, Job  # noqa: E402
from pocr_bench.bench.run import training_inputs  # noqa: E402
from pocr_bench.learn import policies  # noqa: E402
from pocr_bench.learn import train as training  # noqa: E402


def torch_default(cnn) -> None:
    """The CNN as it was: PyTorch's default initialisation of each convolution, and ReLU."""
    layers = []
    for layer in cnn.features:
        if isinstance(layer, nn.Conv2d):
            layer.reset_parameters()
            layers.append(layer)
        else:
            layers.append(nn.ReLU(inplace=True))
    cnn.features = nn.Sequential(*layers)


def main():

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a run folder with the task's demos (demos/TASK.h5)")
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    preset, method = PRESETS["study"], get_method("scratch")
    frames = training_inputs(preset, Job(args.task, "scratch", 0, 100), method, args.folder, None).frames
    sample = {k: torch.from_numpy(np.ascontiguousarray(v[:512])) for k, v in frames.inputs.items()}
    built = policies.ScratchFlat.__init__
    for variant in ("he", "torch-default"):

        def build(self, *a, variant=variant, **k):
            built(self, *a, **k)
            if variant == "torch-default":
                torch_default(self.encoder)

        policies.ScratchFlat.__init__ = build
        for seed in args.seeds:
            torch.manual_seed(seed)
            probe = policies.build_policy("scratch_flat", frames.inputs, preset.config.policy)
            with torch.no_grad():
                spread = float(probe.encoder(probe.pixels(sample)["rgb"]).std(0).mean())
            start = time.perf_counter()
            _, result = training.train("scratch_flat", frames, preset.config, seed)
            loss = np.array(result.losses)
            print(
                f"{args.task} {variant:13s} seed {seed}: embedding spread at init {spread:.2g}; loss "
                f"@500 {loss[400:500].mean():.2g}, @1500 {loss[1400:1500].mean():.2g}, "
                f"final {loss[-100:].mean():.2g} ({time.perf_counter() - start:.0f} s)",
                flush=True,
            )
    policies.ScratchFlat.__init__ = built


if __name__ == "__main__":
    main()
