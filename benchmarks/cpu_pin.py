"""What pinning the CPU kernels to AVX2 costs (pocr_bench/cpu.py), against letting each library choose.

    python benchmarks/cpu_pin.py [--steps 200]

Each side is its own process (the kernels are chosen once per process): gradient steps per
second of the bare training loop of `benchmarks/train.py` for one policy of each kind, and the
frozen encoder's images per second, with `POCR_CPU_ISA` unset (pinned) and `native`, best of
two in alternation, one thread. On an AVX2 machine both sides run the same kernels, so the ratio
only shows the noise; on an AVX-512 one it is what the pin gives up.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402
from train import bare_rate  # noqa: E402

from pocr_bench.cpu import CHOICE, PINS, cpu_kernels  # noqa: E402
from pocr_bench.what import build_encoder  # noqa: E402

KINDS = ("flat_mlp", "scratch_flat", "vima")


def side(steps: int) -> dict:
    """This process's figures (run with the environment the comparison gave it)."""
    torch.set_num_threads(1)
    figures = {kind: bare_rate(kind, steps if kind == "flat_mlp" else steps // 10, "cpu") for kind in KINDS}
    encoder = build_encoder("effnet", device="cpu")
    images = np.random.default_rng(0).integers(0, 255, (16, 128, 128, 3), dtype=np.uint8)
    encoder.encode(images[:4])
    start = time.perf_counter()
    encoder.encode(images)
    figures["effnet img/s"] = len(images) / (time.perf_counter() - start)
    return {"kernels": cpu_kernels(), "figures": figures}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--side", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.steps < 10:
        parser.error(f"--steps {args.steps}: at least 10")
    if args.side:
        print(json.dumps(side(args.steps)))
        return
    from_env = {CHOICE, *PINS}
    clean = {k: v for k, v in os.environ.items() if k not in from_env}
    sides = {"pinned": clean, "native": clean | {"POCR_CPU_ISA": "native"}}
    best: dict[str, dict] = {}
    for _ in range(2):
        for name, env in sides.items():
            command = [sys.executable, __file__, "--side", "--steps", str(args.steps)]
            found = json.loads(
                subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout
            )
            kept = best.setdefault(name, found)
            for key, value in found["figures"].items():
                kept["figures"][key] = max(kept["figures"][key], value)
    if "+" in best["pinned"]["kernels"]:  # a library loaded before the pin kept its own choice
        sys.exit(f"the pinned side ran unpinned kernels ({best['pinned']['kernels']}): nothing to compare")
    print(f"pinned: {best['pinned']['kernels']}\nnative: {best['native']['kernels']}")
    print(f"  {'':15s} {'pinned':>9s} {'native':>9s} {'pinned/native':>13s}")
    for key in best["pinned"]["figures"]:
        pinned, native = best["pinned"]["figures"][key], best["native"]["figures"][key]
        label = key if key.endswith("/s") else f"{key} steps/s"
        print(f"  {label:22s} {pinned:9.1f} {native:9.1f} {pinned / native:13.2f}")


if __name__ == "__main__":
    main()
