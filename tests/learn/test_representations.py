"""Slot and flat encodings of demo files: cached, keyed by what changes them, shared masks."""

import numpy as np
import pytest
import torch

import pocr_bench.what as what
import pocr_bench.where.features as features
from pocr_bench.bench.segcheck import run_segcheck
from pocr_bench.learn.representations import (
    FlatDataset,
    SlotConfig,
    SlotDataset,
    SlotRepresentation,
    checkpoints_key,
)
from pocr_bench.what import weights as W
from pocr_bench.where.pipeline import WhereConfig
from pocr_bench.where.weightfree import FelzenszwalbSegmenter

from ..checkpoints import save_official


def test_slot_cache_reuses_recomputes_and_rebuilds(demos, tmp_path):
    config = SlotConfig(WhereConfig("gt", num_slots=4), what="effnet", location="bbox")
    first = SlotDataset(demos, config, cache_root=tmp_path)
    arrays = first.load()
    assert first.rebuilt
    frames = len(arrays["episode"])
    # Two cups + robot: the fourth slot could never be filled, so it is left out.
    assert arrays["embeddings"].shape == (frames, 3, 1280)
    assert arrays["locations"].shape == (frames, 3, 4) and arrays["valid"].shape == (frames, 3)
    # Each object fills its slot in every episode's first frame and in most others: now that the
    # cups stand anywhere, the arm can hide one at the end of an episode (20 % of frames here).
    starts = np.r_[True, arrays["episode"][1:] != arrays["episode"][:-1]]
    assert arrays["valid"][starts].all() and (arrays["valid"].mean(axis=0) >= 0.75).all()
    again = SlotDataset(demos, config, cache_root=tmp_path)
    np.testing.assert_array_equal(again.load()["embeddings"], arrays["embeddings"])
    assert not again.rebuilt
    # Every location variant reads the same encoding (the cache holds boxes and centroids).
    centroid = SlotDataset(
        demos, SlotConfig(WhereConfig("gt", num_slots=4), location="centroid"), cache_root=tmp_path
    )
    assert (
        centroid.path == first.path and centroid.load()["locations"].shape[-1] == 2 and not centroid.rebuilt
    )
    assert (
        SlotDataset(demos, SlotConfig(WhereConfig("gt", num_slots=4), location="none"), cache_root=tmp_path)
        .load()["locations"]
        .shape[-1]
        == 0
    )
    other = SlotDataset(demos, SlotConfig(WhereConfig("gt", num_slots=3)), cache_root=tmp_path)
    assert other.path != first.path
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(threads + 1)
    try:  # the thread count changes the encoder's bytes, so it keys the file
        assert SlotDataset(demos, config, cache_root=tmp_path).path != first.path
    finally:
        torch.set_num_threads(threads)
    first.path.write_bytes(first.path.read_bytes()[:-100])  # damage the file
    damaged = SlotDataset(demos, config, cache_root=tmp_path)
    np.testing.assert_array_equal(damaged.load()["embeddings"], arrays["embeddings"])
    assert damaged.rebuilt


def test_every_what_and_screening_over_one_segmenter_encodes_from_one_set_of_its_masks(
    demos, tmp_path, monkeypatch
):
    """The segmenter's masks are computed once per demo file and segmenter: the slot arrays of
    every "what" and screening setting are what segmenting every frame again gives, bit for bit."""
    calls = []
    propose = FelzenszwalbSegmenter.propose
    monkeypatch.setattr(
        FelzenszwalbSegmenter,
        "propose",
        lambda self, rgb, seg=None: calls.append(1) or propose(self, rgb, seg),
    )
    configs = [
        SlotConfig(WhereConfig("felzenszwalb", num_slots=6), what="none"),
        SlotConfig(WhereConfig("felzenszwalb", num_slots=6, screening=False), what="none"),
        SlotConfig(WhereConfig("felzenszwalb", num_slots=6), what="scratch"),
    ]
    fresh = [
        SlotDataset(demos, c, cache_root=tmp_path / "fresh", share_proposals=False).load() for c in configs
    ]
    segmented_each_time = len(calls)
    calls.clear()
    shared = [SlotDataset(demos, c, cache_root=tmp_path / "shared").load() for c in configs]
    frames = len(fresh[0]["episode"])
    # Once per stored frame (plus each pipeline's reference frame), not once per configuration.
    assert segmented_each_time >= 3 * frames and len(calls) <= frames + len(configs)
    for a, b in zip(fresh, shared):
        assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
    assert len(list((tmp_path / "shared").glob("*.npz"))) == len(configs) + 1  # + the one set of masks
    # The run folder's segmenter check reads the same masks and scores them the same.
    scored = ["frames", "fg_ari_mean", "fg_ari_min", "binding_accuracy", "bindings_counted", "num_slots"]
    calls.clear()
    cached = run_segcheck(demos, "felzenszwalb", proposals_from=tmp_path / "shared")
    assert len(calls) <= 1  # the reference frame alone
    fresh_check = run_segcheck(demos, "felzenszwalb")
    assert [cached[k] for k in scored] == [fresh_check[k] for k in scored]
    # Ground truth's masks are the segmentation itself: nothing to keep.
    gt = SlotDataset(demos, SlotConfig(WhereConfig("gt")), cache_root=tmp_path / "gt")
    gt.load()
    assert len(list((tmp_path / "gt").glob("*.npz"))) == 1


def test_the_slot_pipeline_and_its_cache_follow_the_configured_device(demos, tmp_path, monkeypatch):
    """compute.device reaches the segmenter's features and the frozen encoder (a CUDA run encodes
    on the GPU, not wherever torch finds one), and a cache made on another device than the CPU is
    another file. Checked on the CPU: the calls are recorded, then served by the CPU."""
    seen = []
    build_encoder, dense_featurizer = what.build_encoder, features.dense_featurizer

    def encoder_on(name, weights_dir=None, device=None, numerics=None):
        seen.append(("encoder", device))
        return build_encoder(name, weights_dir, "cpu", numerics)

    def features_on(stride=8, weights_dir=None, device=None):
        seen.append(("features", device))
        return dense_featurizer(stride, weights_dir, "cpu")

    monkeypatch.setattr(what, "build_encoder", encoder_on)
    monkeypatch.setattr(features, "dense_featurizer", features_on)
    config = SlotConfig(WhereConfig("felzenszwalb", num_slots=4), device="cuda")
    SlotRepresentation.from_demos(demos, config)
    assert seen == [("features", "cuda"), ("encoder", "cuda")]
    cpu = SlotConfig(WhereConfig("felzenszwalb", num_slots=4))
    assert config.key() != cpu.key()
    assert (
        SlotDataset(demos, config, cache_root=tmp_path).path
        != SlotDataset(demos, cpu, cache_root=tmp_path).path
    )
    assert (
        FlatDataset(demos, "effnet", tmp_path, device="cuda").path
        != FlatDataset(demos, "effnet", tmp_path).path
    )
    # What is fitted on the features (screening) is keyed by their name: it names the device.
    monkeypatch.undo()
    assert features.dense_featurizer(8, None, "meta")[0] == "effnet_stride8-meta"
    assert features.dense_featurizer(8, None, "cpu")[0] == "effnet_stride8"


def test_an_encoding_is_keyed_by_its_checkpoint_and_refuses_a_changed_one(tmp_path):
    first, second = tmp_path / "A", tmp_path / "B"
    save_official("r3m", first)
    save_official("r3m", second)
    checkpoint = torch.load(W.checkpoint_path("r3m", second), weights_only=True)
    checkpoint["r3m"]["module.convnet.conv1.weight"] += 1e-3  # another checkpoint of the same shape
    torch.save(checkpoint, W.checkpoint_path("r3m", second))
    assert checkpoints_key((None,), first) == ""
    assert checkpoints_key(("r3m",), first) != checkpoints_key(("r3m",), second)
    demos = tmp_path / "demos.h5"
    demos.write_bytes(b"the cache key reads the file's digest only")
    flat = [FlatDataset(demos, "r3m", tmp_path / "cache", folder).path for folder in (first, second)]
    slots = [
        SlotDataset(demos, SlotConfig(what="r3m"), tmp_path / "cache", folder).path
        for folder in (first, second)
    ]
    assert flat[0] != flat[1] and slots[0] != slots[1]
    # The embedded model keys a cache as well (its file is the pinned one).
    assert checkpoints_key(("effnet",), first) == checkpoints_key(("effnet",), second) != ""
    # A file changed after its first use is refused where an encoding would be made from it.
    torch.save({"r3m": {}}, W.checkpoint_path("r3m", first))
    with pytest.raises(W.WeightsError, match="r3m.*not the file first used or published"):
        FlatDataset(demos, "r3m", tmp_path / "cache", first)
