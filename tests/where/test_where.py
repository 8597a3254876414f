"""Where: FG-ARI, NMS, screening, binding, slots and segcheck."""

import json
import subprocess
import sys

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from pocr_bench.where.binding import SlotBinder, location_features, roi_pool
from pocr_bench.where.metrics import (
    BINDING_ERROR,
    adjusted_rand_index,
    fg_ari,
    labels_from_masks,
    reference_assignment,
    slot_errors,
    slot_objects_of,
)
from pocr_bench.where.nms import greedy_nms
from pocr_bench.where.screening import elbow, fit_background

from ..runs import cli_command


def test_ari_matches_sklearn_on_random_label_maps():
    rng = np.random.default_rng(0)
    for _ in range(100):
        gt = rng.integers(0, rng.integers(1, 6), size=(12, 12))
        pred = rng.integers(0, rng.integers(1, 6), size=(12, 12))
        foreground = gt != 0
        expected = adjusted_rand_score(gt[foreground], pred[foreground]) if foreground.any() else 1.0
        assert abs(fg_ari(gt, pred) - expected) < 1e-9
    assert adjusted_rand_index([3, 3, 3], [1, 1, 1]) == 1.0


def test_fg_ari_ignores_background_but_not_predicted_background():
    gt = np.zeros((4, 4), int)
    gt[:2] = 1
    gt[2:] = 2
    pred = gt.copy()
    pred[gt == 0] = 7
    assert fg_ari(gt, pred) == 1.0
    merged = np.ones_like(gt)
    assert fg_ari(gt, merged) < 0.01


def _disc(shape, cy, cx, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def test_nms_keeps_largest_foreground_first_and_drops_overlaps_and_background():
    shape = (40, 40)
    big = _disc(shape, 20, 20, 10)
    inside = _disc(shape, 20, 20, 5)  # mostly covered by big
    apart = _disc(shape, 5, 5, 3)
    table = np.zeros(shape, bool)
    table[30:] = True  # a background band
    on_table = np.zeros(shape, bool)
    on_table[32:38, 5:30] = True
    masks = np.stack([inside, apart, big, on_table])
    assert greedy_nms(masks, table, 0.3, 0.5) == [2, 1]
    assert greedy_nms(masks, None, 1.0, 1.0) == [2, 3, 0, 1]  # nothing suppressed: area order
    assert greedy_nms(masks, None, 0.3, 1.0) == [2, 3, 1]  # the covered disc goes
    assert greedy_nms(masks, None, 0.3, 1.0, min_area=200) == [2]
    assert greedy_nms(masks[:0]) == []


def _scene(rng, positions, colours, shape=(48, 48)):
    rgb = np.full(shape + (3,), 120, np.uint8)
    masks = []
    for (cy, cx), colour in zip(positions, colours):
        m = _disc(shape, cy, cx, 5)
        rgb[m] = colour
        masks.append(m)
    rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, np.stack(masks)


def _colour_features(images):
    """A stand-in dense featurizer: per-cell mean colour, enough to tell discs apart."""
    x = images.astype(np.float32).reshape(len(images), 12, 4, 12, 4, 3).mean((2, 4))
    return np.concatenate([x, 255 - x], axis=-1).transpose(0, 3, 1, 2)


def test_binding_recovers_a_permutation_under_noise_and_occlusion():
    rng = np.random.default_rng(1)
    colours = [(220, 30, 30), (30, 200, 40), (40, 60, 220), (230, 220, 40)]
    ref_rgb, ref_masks = _scene(rng, [(10, 10), (10, 36), (36, 10), (36, 36)], colours)
    ref_features = roi_pool(_colour_features(ref_rgb[None])[0], ref_masks)
    binder = SlotBinder(ref_features, num_slots=6)
    for trial in range(10):
        order = rng.permutation(4)
        positions = [(int(rng.integers(8, 40)), int(rng.integers(8, 40))) for _ in range(4)]
        rgb, masks = _scene(rng, positions, [colours[i] for i in order])
        masks = masks.copy()
        masks[0, : masks.shape[1] // 2 + positions[0][0] - 2] = False  # half hide the first disc
        features = roi_pool(_colour_features(rgb[None])[0], masks)
        result = binder.bind(masks, features)
        for candidate, slot in enumerate(order):
            if masks[candidate].any():
                assert result.assignment[slot] == candidate, (trial, order, result.assignment)
        assert not result.valid[4:].any()  # slots without a reference stay empty


def test_tracking_keeps_identical_objects_in_their_slots():
    rng = np.random.default_rng(2)
    same = [(200, 40, 40), (200, 40, 40)]
    rgb, masks = _scene(rng, [(12, 12), (12, 36)], same)
    binder = SlotBinder(roi_pool(_colour_features(rgb[None])[0], masks), num_slots=2, position_weight=1.0)
    previous = binder.bind(masks, roi_pool(_colour_features(rgb[None])[0], masks))
    for step in range(1, 6):  # the two look-alikes drift; their order in the proposals flips
        rgb, masks = _scene(rng, [(12 + 2 * step, 36), (12 + 2 * step, 12)], same)
        previous = binder.bind(masks, roi_pool(_colour_features(rgb[None])[0], masks), previous)
        assert list(previous.assignment) == [1, 0]


def test_location_features():
    masks = np.zeros((3, 10, 20), bool)
    masks[0, 2:4, 5:10] = True
    bbox = location_features(masks, np.array([True, False, False]), "bbox")
    np.testing.assert_allclose(bbox[0], [5 / 20, 2 / 10, 10 / 20, 4 / 10])
    assert not bbox[1:].any()
    centroid = location_features(masks, np.array([True, False, False]), "centroid")
    np.testing.assert_allclose(centroid[0], [7.5 / 20, 3 / 10])  # pixel centres
    assert location_features(masks, np.ones(3, bool), "none").shape == (3, 0)
    with pytest.raises(ValueError):
        location_features(masks, np.ones(3, bool), "polygon")


def test_binding_accuracy_counts_swaps():
    seg = np.zeros((8, 8), int)
    seg[:4, :4] = 1
    seg[4:, 4:] = 2
    good = np.stack([seg == 1, seg == 2])
    swapped = good[::-1]
    # segcheck's procedure: the first frame assigns objects to slots, later frames are checked.
    assigned = reference_assignment(seg, good, [1, 2])
    assert assigned == {1: 0, 2: 1}
    expected = slot_objects_of(assigned, 2)
    assert slot_errors(seg, good, expected, [1, 2], min_iou=0.0, min_pixels=1) == []
    assert [e.kind for e in slot_errors(seg, swapped, expected, [1, 2], min_iou=0.0, min_pixels=1)] == [
        BINDING_ERROR,
        BINDING_ERROR,
    ]
    assert labels_from_masks(good)[0, 0] == 1 and labels_from_masks(good)[7, 7] == 2


def test_elbow_rule():
    assert elbow([100, 40, 35, 34], [2, 3, 4, 5]) == 3
    assert elbow([100, 90, 80], [2, 3, 4], gain=0.05) == 4


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from pocr_bench.demos.dataset import collect

    out = tmp_path_factory.mktemp("segdemos")
    collect("pick_up_cup", num_demos=3, seed=5, out_dir=out, image_size=128, progress=False)
    return out / "pick_up_cup.h5"


def test_screening_removes_table_and_floor(demos):
    from pocr_bench.demos.reader import read_demos
    from pocr_bench.what.efficientnet import load_effnet

    _, episodes = read_demos(demos)
    effnet = load_effnet()
    featurize = lambda images: effnet.dense_features(images, stride=8).numpy()  # noqa: E731
    images = np.stack([frame for d in episodes for frame in d.rgb[:3]])
    model = fit_background(images, featurize)
    assert model.foreground.any() and not model.foreground.all()
    segs = np.stack([s for d in episodes for s in d.seg[:3]])
    background = model.background_masks(featurize(images), images.shape[1:3])
    table = segs == 0
    objects = (segs != 0) & (segs != 3)  # the cups
    assert background[table].mean() > 0.85  # most of the table and floor is screened out
    assert background[objects].mean() < 0.3  # most cup pixels survive


def _scikit_image_merge(rgb, labels, threshold):
    from skimage import graph

    rag = graph.rag_mean_color(rgb.astype(np.float64), labels, mode="distance")
    return graph.cut_threshold(labels, rag, threshold, in_place=False)


def test_the_region_merge_gives_scikit_images_labels_on_demo_frames(demos):
    """Bit for bit, numbering included (it orders masks of equal area), at thresholds that merge
    little, the default, and much."""
    from skimage.segmentation import felzenszwalb

    from pocr_bench.demos.reader import read_demos
    from pocr_bench.where.weightfree import merge_similar_regions

    _, episodes = read_demos(demos)
    frames = [frame for d in episodes for frame in d.rgb[::4]]
    assert len(frames) >= 6
    merged_counts = set()
    for rgb in frames:
        labels = felzenszwalb(rgb, scale=60, sigma=0.6, min_size=12)
        for threshold in (15.0, 45.0, 100.0):
            ours = merge_similar_regions(rgb, labels, threshold)
            np.testing.assert_array_equal(ours, _scikit_image_merge(rgb, labels, threshold))
            merged_counts.add((labels.max() + 1, ours.max() + 1))
    assert any(after < before for before, after in merged_counts)  # regions did merge


def test_the_region_merge_matches_on_ties_borders_and_the_threshold_itself():
    """Regions of equal area, regions touching the border only diagonally, and colours exactly
    the threshold apart (kept apart: a merge needs a smaller distance)."""
    from pocr_bench.where.weightfree import merge_similar_regions

    rng = np.random.default_rng(7)
    for trial in range(40):
        size = rng.integers(4, 24, 2)
        labels = rng.integers(0, rng.integers(2, 9), size)
        if trial % 2:  # blocky regions of equal area
            labels = np.kron(rng.permutation(16).reshape(4, 4) % rng.integers(2, 16), np.ones((3, 3), int))
        labels = np.unique(labels, return_inverse=True)[1].reshape(labels.shape)
        palette = rng.choice([0.0, 45.0, 44.0, 46.0, 90.0], (labels.max() + 1, 3))
        palette[:, 1:] = rng.choice([0.0, 3.0], (labels.max() + 1, 2)) if trial % 3 else 0.0
        rgb = palette[labels].astype(np.uint8)
        for threshold in (45.0, 20.0):
            np.testing.assert_array_equal(
                merge_similar_regions(rgb, labels, threshold), _scikit_image_merge(rgb, labels, threshold)
            )


def test_segcheck_gt_is_perfect_and_reports_json(demos, tmp_path):
    report_path = tmp_path / "segcheck.json"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "segcheck",
            "--data",
            str(demos),
            "--where",
            "gt",
            "--report-json",
            str(report_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    assert {"task", "where", "frames", "fg_ari_mean", "binding_accuracy"} <= set(report)
    assert report["task"] == "pick_up_cup" and report["frames"] > 10
    assert report["fg_ari_mean"] == 1.0 and report["binding_accuracy"] >= 0.99
    assert "binding acc." in result.stdout


def test_segcheck_weight_free_runs_with_screening(demos):
    from pocr_bench.bench.segcheck import run_segcheck

    report = run_segcheck(demos, "felzenszwalb", max_demos=2)
    assert report["screening"] and report["screening_fit_seconds"] > 0
    assert 0.0 < report["fg_ari_mean"] <= 1.0 and 0.0 <= report["binding_accuracy"] <= 1.0


def test_segcheck_bad_input_is_one_line(tmp_path):
    missing = subprocess.run(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "segcheck",
            "--data",
            str(tmp_path / "no.h5"),
            "--where",
            "gt",
        ],
        capture_output=True,
        text=True,
    )
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "does not exist" in missing.stderr
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    bad = subprocess.run(
        cli_command("segcheck", "--data", str(junk), "--where", "gt"),
        capture_output=True,
        text=True,
    )
    assert (
        bad.returncode == 2
        and "not a readable HDF5 demo file" in bad.stderr
        and "Traceback" not in bad.stderr
    )


def test_slot_cache_reuses_recomputes_and_rebuilds(demos, tmp_path):
    from pocr_bench.learn.representations import SlotConfig, SlotDataset
    from pocr_bench.where.pipeline import WhereConfig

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
    from pocr_bench.learn.representations import SlotConfig, SlotDataset
    from pocr_bench.where.pipeline import WhereConfig
    from pocr_bench.where.weightfree import FelzenszwalbSegmenter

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
    from pocr_bench.bench.segcheck import run_segcheck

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
    import pocr_bench.what as what
    import pocr_bench.where.features as features
    from pocr_bench.learn.representations import FlatDataset, SlotConfig, SlotDataset, SlotRepresentation
    from pocr_bench.where.pipeline import WhereConfig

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


def test_nms_says_why_each_mask_was_dropped():
    from pocr_bench.where.nms import suppress

    shape = (40, 40)
    table = np.zeros(shape, bool)
    table[30:] = True
    on_table = np.zeros(shape, bool)
    on_table[32:38, 5:30] = True
    tiny = np.zeros(shape, bool)
    tiny[2, 2] = True
    masks = np.stack([_disc(shape, 20, 20, 5), _disc(shape, 20, 20, 10), on_table, tiny])
    result = suppress(masks, table, 0.3, 0.5, min_area=3)
    assert (result.kept, result.screened, result.suppressed, result.too_small) == ([1], [2], [0], [3])
