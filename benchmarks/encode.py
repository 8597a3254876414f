"""Slot encoding speed: images per second of `encode_episode` on a demo file, per encoder setting.

    python benchmarks/encode.py [--data demos.h5] [--episodes 6] [--where gt]

Every episode of the first ``--episodes`` demos is bound (ground-truth masks by default) and each
valid slot's masked frame embedded by EfficientNet-Lite0, as a `pocr/gt-effnet` run's slot
cache does, with one torch thread (the runs' `compute.threads`). Measured side by side, each
setting three times in alternation (the best kept):

- fp32, NCHW tensors, 64 images a forward pass: the reference every cache so far was made with,
  as it ran before its activations worked in place, and as it runs now (the same numbers);
- 8 or 4 images a pass (`--set what.encoder_batch=8`), BatchNorm folded into the convolutions
  (`--set what.fold_batchnorm=true`), NHWC tensors (`--set what.channels_last=true`);
- bf16 autocast (`--set what.precision=bf16`), where it measures close to fp32; elsewhere it is
  refused, and the line says so.

Each line gives images/s, the ratio to the reference as it ran before (goal >= 2x) and the
smallest cosine similarity of a slot embedding to the reference's. Then the encoder alone at several batch
sizes: whether batching slots across episodes (more images a pass) would help. Without
``--data`` a 10-demo pick_up_cup file is collected first (about 10 s).
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
import torch  # noqa: E402

from pocr_bench.demos.dataset import collect  # noqa: E402
from pocr_bench.demos.reader import read_demos  # noqa: E402
from pocr_bench.errors import UsageError  # noqa: E402
from pocr_bench.learn.representations import SlotConfig, SlotRepresentation, encode_episode  # noqa: E402
from pocr_bench.what import build_encoder  # noqa: E402
from pocr_bench.what.encoder import Numerics  # noqa: E402
from pocr_bench.where.pipeline import WhereConfig  # noqa: E402

SETTINGS = {
    "fp32, NCHW, batch 64": Numerics(),
    "fp32, NCHW, batch 8": Numerics(batch_size=8),
    "fp32, NCHW, batch 8, folded BN": Numerics(batch_size=8, fold_batchnorm=True),
    "fp32, NCHW, batch 4, folded BN": Numerics(batch_size=4, fold_batchnorm=True),
    "fp32, NHWC, batch 8, folded BN": Numerics(channels_last=True, batch_size=8, fold_batchnorm=True),
    "bf16, NCHW, batch 8, folded BN": Numerics("bf16", False, 8, True),
}
REFERENCE = "fp32, NCHW, batch 64"
BEFORE = "the reference, ReLU6 not in place"


def encode_all(representation, encoder, demos) -> tuple[float, np.ndarray]:
    """Seconds to encode every episode, and the embeddings of every valid slot in order."""
    start = time.perf_counter()
    parts = [encode_episode(representation.pipeline, encoder, d.rgb, d.seg, "bbox") for d in demos]
    seconds = time.perf_counter() - start
    return seconds, np.concatenate([p["embeddings"][p["valid"]] for p in parts])


def batch_rate(encoder, images: torch.Tensor, batch: int, repeats: int = 2) -> float:
    inputs = encoder.preprocess(images.permute(0, 3, 1, 2).float())
    best = 0.0
    with torch.no_grad():
        for _ in range(repeats):
            start = time.perf_counter()
            for chunk in inputs.split(batch):
                encoder.embed(chunk)
            best = max(best, len(inputs) / (time.perf_counter() - start))
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a demo file (default: collect 10 pick_up_cup demos)")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--where", default="gt")
    args = parser.parse_args()
    torch.set_num_threads(1)

    data = args.data
    if data is None:
        data = Path(
            collect("pick_up_cup", 10, 0, tempfile.mkdtemp(prefix="pocr-bench-"), progress=False).path
        )
    file = read_demos(data, args.episodes)
    demos = file[1]
    representation = SlotRepresentation.from_demos(data, SlotConfig(WhereConfig(args.where)), demos=file)
    encoders = {}
    for label, numerics in SETTINGS.items():
        try:
            encoders[label] = build_encoder("effnet", None, "cpu", numerics)
        except UsageError as e:
            print(f"{label}: not run: {e}")
    # The reference as it ran before its ReLU6 worked in place (the same numbers, slower).
    before = copy.deepcopy(encoders[REFERENCE])
    for module in before.modules():
        if isinstance(module, torch.nn.ReLU6):
            module.inplace = False
    encoders = {BEFORE: before, **encoders}
    encode_all(representation, encoders[REFERENCE], demos[:1])  # warm up
    best = dict.fromkeys(encoders, float("inf"))
    embeddings = {}
    for _ in range(3):
        for label, encoder in encoders.items():
            seconds, embeddings[label] = encode_all(representation, encoder, demos)
            best[label] = min(best[label], seconds)
    reference = embeddings[REFERENCE]
    images = len(reference)
    print(f"encode_episode, {len(demos)} episodes of {data.name}, {images} slot images, 1 thread:")
    for label in encoders:
        a, b = torch.from_numpy(embeddings[label]), torch.from_numpy(reference)
        cosine = torch.nn.functional.cosine_similarity(a, b).min().item()
        rate = images / best[label]
        ratio = best[BEFORE] / best[label]
        print(
            f"  {label:32s} {rate:7.1f} img/s   {ratio:4.2f}x (goal >= 2x)   min cosine to fp32 {cosine:.6f}"
        )
    frames = torch.from_numpy(np.concatenate([d.rgb for d in demos]))
    per_episode = images // len(demos)
    print("the encoder alone (fp32, NCHW), by batch size:")
    for batch in (4, 8, 16, per_episode, 64):
        print(f"  batch {batch:3d}: {batch_rate(encoders[REFERENCE], frames, batch):7.1f} img/s")


if __name__ == "__main__":
    main()
