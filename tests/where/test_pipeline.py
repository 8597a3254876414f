"""The where pipeline: its kernels compiled at setup, so that a run's first frame compiles nothing."""

import subprocess
import sys


def test_setup_compiles_every_kernel_a_frame_needs():
    """`pocr-bench setup` compiles the kernels so that a run's first frame does not: after
    ``compile_kernels`` a whole pipeline frame (128², channels-last features, screening)
    compiles nothing more."""
    script = """
import numba, numpy as np
from pocr_bench.where import kernels
from pocr_bench.where.binding import SlotBinder, describe
from pocr_bench.where.nms import suppress
from pocr_bench.where.screening import BackgroundModel
from pocr_bench.where.pipeline import compile_kernels
compile_kernels()
def compiled():
    kinds = numba.core.registry.CPUDispatcher
    return {n: len(f.signatures) for n, f in vars(kernels).items() if isinstance(f, kinds)}
before = compiled()
rng = np.random.default_rng(0)
masks = rng.random((6, 128, 128)) < 0.05
features = np.ascontiguousarray(rng.normal(size=(28, 28, 40)).astype(np.float32)).transpose(2, 0, 1)
model = BackgroundModel(rng.normal(size=(3, 40)).astype(np.float32), np.array([True, False, True]))
nms = suppress(masks, model.background_masks(features[None], (128, 128))[0], 0.9, 0.9, 1)
pooled, centroids = describe(features, masks, nms.boxes, nms.kept)
binder = SlotBinder(pooled, num_slots=8)
binder.bind(masks, pooled, binder.bind(masks, pooled, None, centroids, nms.kept), centroids, nms.kept)
assert len(nms.kept) > 1 and sum(before.values()) >= 6, (nms.kept, before)
assert compiled() == before, (before, compiled())
"""
    subprocess.run([sys.executable, "-c", script], check=True, timeout=300)
