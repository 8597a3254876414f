"""What `what.precision=bf16` does to EfficientNet-Lite0 on this machine, against fp32.

    python benchmarks/bf16.py [--write-probe] [--repeats 3]

Prints the CPU's capability (torch's kernel level, native bfloat16 or not), then, for whole frames
and for masked slots (a frame times one object's mask, as the slot encoder sees them), the
smallest and the median cosine similarity of a bf16 embedding to its fp32 one, and images per
second both ways (best of ``--repeats``, alternated). The encoder accepts bf16 only where the
smallest cosine over the slots of ``pocr_bench/what/bf16_probe.npz`` is at least 0.999; the last
line says whether it would here.

``--write-probe`` first writes that probe file anew: of every task's objects in the first
episode of seeds 0 and 1 (128², PyBullet), the one slot per task whose bf16 embedding drifts
most here. Eight slots keep the check to seconds where bf16 is emulated (under 1 image/s).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402

from pocr_bench.errors import UsageError  # noqa: E402
from pocr_bench.io import atomic_path  # noqa: E402
from pocr_bench.task.spec import task_names  # noqa: E402
from pocr_bench.what import build_encoder  # noqa: E402
from pocr_bench.what.encoder import BF16_MIN_COSINE, BF16_PROBE, Numerics, bf16_probe, native_bf16  # noqa: E402

PROBE_SEEDS = (0, 1)


def first_frames(seeds=PROBE_SEEDS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every task's first frame on each seed, each frame's objects as masked slots, and the
    index of the task each slot comes from."""
    frames, slots, tasks = [], [], []
    for index, task in enumerate(task_names()):
        env = pocr_bench.make_env(task, image_size=128)
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            frames.append(obs["rgb"])
            for label in range(1, len(env.task.objects) + 1):
                slots.append(obs["rgb"] * (obs["seg"] == label)[..., None].astype(np.uint8))
                tasks.append(index)
        env.close()
    return np.stack(frames), np.stack(slots), np.array(tasks)


def write_probe(encoder, slots: np.ndarray, tasks: np.ndarray) -> None:
    """The slot of each task whose bf16 embedding is furthest from its fp32 one."""
    cosine = torch.nn.functional.cosine_similarity(
        encoder.encode(slots, bf16=True), encoder.encode(slots, bf16=False)
    )
    chosen = [int(np.flatnonzero(tasks == t)[cosine[tasks == t].argmin()]) for t in np.unique(tasks)]
    with atomic_path(BF16_PROBE, ".npz") as staging:
        np.savez_compressed(staging, slots=slots[chosen])


def timed_embeddings(encoder, images, bf16: bool, repeats: int) -> tuple[float, torch.Tensor]:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        out = encoder.encode(images, bf16=bf16)
        best = min(best, time.perf_counter() - start)
    return len(images) / best, out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write-probe", action="store_true", help="write the probe file anew first")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    frames, slots, tasks = first_frames()
    encoder = build_encoder("effnet", device="cpu", numerics=Numerics(batch_size=8))
    if args.write_probe:
        write_probe(encoder, slots, tasks)
        print(f"wrote {BF16_PROBE} ({len(np.unique(tasks))} slots)")
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"CPU: torch kernels {capability}, native bfloat16: {native_bf16('cpu')}")
    print("| images | n | cosine min | cosine median | fp32 img/s | bf16 img/s | bf16 / fp32 |")
    print("|---|---|---|---|---|---|---|")
    for label, images in (("whole frames", frames), ("masked slots", slots), ("the probe", bf16_probe())):
        exact_speed, exact = timed_embeddings(encoder, images, False, args.repeats)
        reduced_speed, reduced = timed_embeddings(encoder, images, True, args.repeats)
        cosine = torch.nn.functional.cosine_similarity(reduced, exact)
        print(
            f"| {label} | {len(images)} | {cosine.min():.4f} | {cosine.median():.4f} | "
            f"{exact_speed:.1f} | {reduced_speed:.1f} | {reduced_speed / exact_speed:.2f} |"
        )
    try:
        build_encoder("effnet", device="cpu", numerics=Numerics("bf16", batch_size=8))
        print(f"what.precision=bf16 is accepted here (every probe slot >= {BF16_MIN_COSINE})")
    except UsageError as refused:
        print(f"what.precision=bf16 is refused here: {refused}")


if __name__ == "__main__":
    main()
