"""Where-pipeline speed: screening + NMS + binding per frame, and batched slot encoding.

    python benchmarks/where.py [--repeats 200]

1. For 5, 10 and 20 candidate masks on a 128² frame: the time to screen the background, run
   greedy NMS, ROI-pool the descriptors and bind to 10 slots (goal ≤ 0.5 ms at 20 masks; the
   paper reports 2.7 ms NMS + 1.2 ms Hungarian). The dense feature map is given: computing it
   is the encoder's cost, measured separately (like SAM's 1.5 s in the paper).
2. Slot encoding through `encode_episode` (dense features and binding per frame, masking every
   slot of every frame, EfficientNet-Lite0 in batches of 64) against the bare encoder forward on
   the same number of pre-made 224² inputs (goal ≥ 0.9 of its throughput).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from pocr_bench.learn.representations import encode_episode  # noqa: E402
from pocr_bench.what.efficientnet import load_effnet  # noqa: E402
from pocr_bench.where.binding import SlotBinder, describe, roi_pool  # noqa: E402
from pocr_bench.where.gt import GroundTruthSegmenter  # noqa: E402
from pocr_bench.where.nms import suppress  # noqa: E402
from pocr_bench.where.pipeline import WhereConfig, WherePipeline, compile_kernels  # noqa: E402
from pocr_bench.where.screening import BackgroundModel  # noqa: E402


def random_masks(rng, count, size=128):
    yy, xx = np.mgrid[:size, :size]
    masks = []
    for _ in range(count):
        cy, cx, r = rng.integers(10, size - 10), rng.integers(10, size - 10), rng.integers(4, 14)
        masks.append((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r)
    return np.stack(masks)


STAGES = ("screening", "NMS", "ROI pooling", "binding")


def time_where(count: int, repeats: int, rng) -> dict[str, float]:
    """Median milliseconds per frame of each stage and of the whole (``total``)."""
    channels, cells = 40, 28
    centroids = rng.normal(size=(4, channels)).astype(np.float32)
    model = BackgroundModel(
        centroids / np.linalg.norm(centroids, axis=1, keepdims=True), np.array([True, False, True, False])
    )
    features = rng.normal(size=(channels, cells, cells)).astype(np.float32)
    masks = random_masks(rng, count)
    binder = SlotBinder(roi_pool(features, masks[:10]), num_slots=10)
    previous = None
    times = {stage: [] for stage in STAGES + ("total",)}
    for _ in range(repeats):
        marks = [time.perf_counter()]
        background = model.background_masks(features[None], (128, 128))[0]
        marks.append(time.perf_counter())
        nms = suppress(masks, background, 0.3, 0.5, 8)
        marks.append(time.perf_counter())
        pooled, mask_centroids = describe(features, masks, nms.boxes, nms.kept)
        marks.append(time.perf_counter())
        previous = binder.bind(masks, pooled, previous, mask_centroids, nms.kept)
        marks.append(time.perf_counter())
        for stage, start, end in zip(STAGES, marks, marks[1:]):
            times[stage].append(end - start)
        times["total"].append(marks[-1] - marks[0])
    return {stage: 1000 * statistics.median(values) for stage, values in times.items()}


def time_encoding(frames: int, slots: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    encoder = load_effnet()
    rgb = rng.integers(0, 255, (frames, 128, 128, 3), dtype=np.uint8)
    seg = np.zeros((frames, 128, 128), np.int32)
    for i, mask in enumerate(random_masks(rng, slots)):
        seg[:, mask] = i + 1
    featurize = lambda images: encoder.dense_features(images, stride=8).numpy()  # noqa: E731
    config = WhereConfig("gt", num_slots=slots)
    pipeline = WherePipeline(config, GroundTruthSegmenter(), featurize, None, rgb[0], seg[0])
    # Warm both paths once, then time each; the bare forward gets the same number of slots.
    slots = encode_episode(pipeline, encoder, rgb, seg, "bbox")["valid"]
    count = int(slots.sum())
    # The bare forward gets the very inputs the pipeline feeds, already preprocessed (same
    # values and memory layout), so only the pipeline's own work differs.
    frames_index, slot_index = np.nonzero(slots)
    with torch.no_grad():
        bare_inputs = encoder.preprocess(torch.from_numpy(rgb[frames_index]).permute(0, 3, 1, 2).float())

    def bare():
        with torch.no_grad():
            for chunk in bare_inputs.split(encoder.batch_size):
                encoder.embed(chunk)

    bare()
    pipeline_seconds = min(
        _seconds(lambda: encode_episode(pipeline, encoder, rgb, seg, "bbox")) for _ in range(2)
    )
    bare_seconds = min(_seconds(bare) for _ in range(2))
    return count / pipeline_seconds, count / bare_seconds


def _seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--frames", type=int, default=16)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    compile_kernels()  # numba's compilation (or cache load) is not the pipeline's cost
    print("screening + NMS + ROI pooling + binding, per 128² frame (10 slots), BLAS on one thread:")
    # A run's workers limit BLAS to their thread count (compute.threads): on a busy machine its
    # threads otherwise wait on each other, and these small products take ten times as long.
    with threadpool_limits(1):
        for count in (5, 10, 20):
            medians = time_where(count, args.repeats, rng)
            stages = ", ".join(f"{stage} {medians[stage]:.3f}" for stage in STAGES)
            print(
                f"  {count:2d} masks: {medians['total']:6.3f} ms   ({stages}; goal <= 0.5 ms at 20, paper 3.9 ms)"
            )
    pipeline_rate, bare_rate = time_encoding(args.frames, 8)
    print(f"slot encoding, EfficientNet-Lite0, {args.frames} frames x 8 slots:")
    print(
        f"  through encode_episode : {pipeline_rate:7.1f} slots/s (binding with dense features, masking, batching)"
    )
    print(f"  bare encoder forward   : {bare_rate:7.1f} slots/s")
    print(f"  ratio                  : {pipeline_rate / bare_rate:.2f}  (goal >= 0.9)")


if __name__ == "__main__":
    main()
