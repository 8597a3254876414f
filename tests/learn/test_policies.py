"""Policies: shapes, slot order, recurrence, standardisation, the embedding's PCA, the CNN settings
they read."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pocr_bench.config import PolicyConfig
from pocr_bench.learn.policies import ACTION_DIM, POLICIES, build_policy


def _examples(n=6, k=5, d=12, size=32, seed=0):
    rng = np.random.default_rng(seed)
    masks = np.zeros((n, k, size, size), dtype=bool)
    masks[:, :3, 4:20, 6:24] = True  # three valid slots, two empty
    crops = np.zeros((n, k, 32, 32, 3), dtype=np.uint8)
    crops[:, :3] = rng.integers(1, 255, (n, 3, 32, 32, 3))
    return {
        "proprio": rng.normal(size=(n, 2)).astype(np.float32),
        "slots": rng.normal(size=(n, k, d)).astype(np.float32),
        "features": rng.normal(size=(n, 40)).astype(np.float32),
        "rgb": rng.integers(0, 255, (n, size, size, 3), dtype=np.uint8),
        "masks": masks,
        "crops": crops,
    }


NEEDS = {
    "slot_mlp": ("slots",),
    "slot_attention": ("slots",),
    "flat_mlp": ("features",),
    "scratch_flat": ("rgb",),
    "scratch_slots": ("slots", "rgb", "masks"),
    "crop_slots": ("slots", "crops"),
    "vima": ("slots", "crops"),
    "vima_frozen": ("slots",),
    "rnn": ("slots",),
}


def _only(examples, kind):
    return {k: examples[k] for k in ("proprio", *NEEDS[kind])}


def _batch(examples, kind):
    return {k: torch.from_numpy(v) for k, v in _only(examples, kind).items()}


@pytest.mark.parametrize("kind", POLICIES.names())
def test_policy_shapes(kind):
    examples = _examples()
    policy = build_policy(kind, _only(examples, kind), PolicyConfig(scratch_image_size=32))
    batch = _batch(examples, kind)
    if policy.recurrent:  # (B, T, ...) in, (B, T, 10) out
        batch = {k: v[None].expand(2, *v.shape) for k, v in batch.items()}
        assert policy(batch).shape == (2, 6, ACTION_DIM)
    else:
        assert policy(batch).shape == (6, ACTION_DIM)
    actions, _ = policy.act({k: v[:1] for k, v in _batch(examples, kind).items()})
    assert actions.shape == (1, ACTION_DIM)


@pytest.mark.parametrize("kind", POLICIES.names())
def test_a_policy_names_the_cnn_settings_it_reads(kind):
    """A comparison across a from-scratch CNN's setting takes a policy that does not name it as
    unchanged (the claims' sensitivity): such a policy predicts the same with it changed, and one
    that names it does not."""
    examples = _examples()
    base = PolicyConfig(scratch_image_size=32, scratch_width=8)
    changed = {
        "policy.scratch_image_size": replace(base, scratch_image_size=48),
        "policy.scratch_width": replace(base, scratch_width=4),
    }
    reads = POLICIES.get(kind).info["reads"]  # every built-in policy names them, () for none
    for setting, config in changed.items():
        outputs = []
        for each in (base, config):
            torch.manual_seed(0)
            policy = build_policy(kind, _only(examples, kind), each)
            batch = _batch(examples, kind)
            if policy.recurrent:
                batch = {k: v[None] for k, v in batch.items()}
            with torch.no_grad():
                outputs.append(policy(batch))
        assert torch.equal(*outputs) != (setting in reads), setting


@pytest.mark.parametrize("kind", ["slot_attention", "vima"])
def test_set_policies_ignore_slot_order(kind):
    torch.manual_seed(0)
    examples = _examples()
    policy = build_policy(kind, _only(examples, kind)).eval()
    batch = _batch(examples, kind)
    order = torch.tensor([2, 0, 4, 1, 3])
    shuffled = {k: (v[:, order] if k != "proprio" else v) for k, v in batch.items()}
    torch.testing.assert_close(policy(batch), policy(shuffled), atol=1e-4, rtol=1e-4)
    mlp = build_policy("slot_mlp", _only(examples, "slot_mlp")).eval()
    assert not torch.allclose(mlp(batch), mlp(shuffled))  # the MLP does see order


def test_recurrent_policy_steps_match_the_whole_sequence():
    torch.manual_seed(0)
    examples = _examples()
    policy = build_policy("rnn", _only(examples, "rnn")).eval()
    batch = {k: torch.from_numpy(examples[k])[None] for k in ("proprio", "slots")}  # one sequence of 6 steps
    whole = policy(batch)[0]
    stepped, state = [], None
    for t in range(6):
        actions, state = policy.act({k: v[:, t] for k, v in batch.items()}, state)
        stepped.append(actions)
    torch.testing.assert_close(whole, torch.cat(stepped), atol=1e-5, rtol=1e-5)
    first, _ = policy.act({k: v[:, 0] for k, v in batch.items()})  # no state: an episode's start
    assert torch.allclose(first, whole[:1], atol=1e-5)
    assert not torch.allclose(policy.act({k: v[:, 0] for k, v in batch.items()}, state)[0], first, atol=1e-3)


def test_inputs_are_standardised_inside_the_policy():
    examples = _examples()
    examples["slots"][..., 0] = 1.0  # a constant feature (a slot that is always valid) is only centred
    policy = build_policy("slot_mlp", examples)
    standardised = policy.standardize({k: torch.from_numpy(v) for k, v in examples.items()})
    np.testing.assert_allclose(standardised["slots"].mean((0, 1)).numpy(), 0, atol=1e-5)
    assert torch.all(standardised["slots"][..., 0] == 0)
    np.testing.assert_allclose(standardised["proprio"].std(0, unbiased=False).numpy(), 1, atol=1e-4)
    assert torch.equal(standardised["rgb"], torch.from_numpy(examples["rgb"]))  # pixels are left to the CNNs


def test_frozen_embeddings_are_reduced_by_a_fixed_pca_fitted_on_valid_slots():
    rng = np.random.default_rng(0)
    n, k, d = 40, 3, 16
    embeddings = rng.normal(size=(n, k, d)) * np.r_[10.0, 5.0, np.full(d - 2, 0.1)]  # two dominant directions
    slots = np.concatenate([embeddings, rng.uniform(size=(n, k, 4)), np.ones((n, k, 1))], axis=-1).astype(
        np.float32
    )
    slots[:, 2] = 0  # an empty slot never fits the projection
    examples = {"slots": slots, "proprio": rng.normal(size=(n, 2)).astype(np.float32)}
    policy = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=2)
    reduced = policy.reduce({"slots": torch.from_numpy(slots)})["slots"]
    assert reduced.shape == (n, k, 2 + 4 + 1)
    torch.testing.assert_close(
        reduced[..., 2:], torch.from_numpy(slots[..., d:])
    )  # location and valid flag untouched
    basis = policy.reduce.basis.numpy()
    assert abs(basis[0, 0]) > 0.99 and abs(basis[1, 1]) > 0.99  # the two large directions, largest first
    again = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=2)
    assert torch.equal(
        again.reduce.basis, policy.reduce.basis
    )  # signs fixed: the same examples, the same projection
    assert policy.head[0].in_features == k * 7 + 2
    whole = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=0)
    assert whole.head[0].in_features == k * (d + 5) + 2
    state = build_policy(
        "flat_mlp", {"features": slots[:, 0], "proprio": examples["proprio"]}, frozen_dim=0, pca_dims=4
    )
    assert state.head[0].in_features == d + 5 + 2  # nothing frozen (the state ceiling): nothing reduced


@pytest.mark.parametrize("kind", ["scratch_flat", "scratch_slots", "crop_slots", "vima"])
def test_pixels_prepared_once_for_a_training_set_give_each_batch_s_prediction_bit_for_bit(kind):
    """The BC loop converts and resizes a pixel policy's images once for the whole training set;
    a batch drawn from that gives exactly what converting the batch's own images gives."""
    rng = np.random.default_rng(0)
    examples = {"proprio": rng.normal(size=(12, 2)).astype(np.float32)}
    if kind in ("scratch_flat", "scratch_slots"):
        examples["rgb"] = rng.integers(0, 256, (12, 128, 128, 3), dtype=np.uint8)
    if kind == "scratch_slots":
        examples["masks"] = rng.random((12, 3, 128, 128)) > 0.7
        examples["masks"][::2, 1] = False  # a slot empty in some frames
        examples["slots"] = rng.normal(size=(12, 3, 5)).astype(np.float32)
    if kind in ("crop_slots", "vima"):
        examples["crops"] = rng.integers(0, 256, (12, 3, 32, 32, 3), dtype=np.uint8)
        examples["crops"][:, 2] = 0  # an empty slot
        examples["slots"] = rng.normal(size=(12, 3, 5)).astype(np.float32)
    torch.manual_seed(0)
    policy = build_policy(kind, examples, PolicyConfig(scratch_image_size=64, scratch_width=8))
    tensors = {k: torch.from_numpy(v) for k, v in examples.items()}
    prepared = policy.pixels(tensors)
    rows = torch.tensor([7, 2, 2, 11])
    with torch.no_grad():
        once = policy.predict_pixels({k: v[rows] for k, v in prepared.items()})
        per_batch = policy({k: v[rows] for k, v in tensors.items()})
    assert torch.equal(once, per_batch)


def test_a_scratch_slot_s_embedding_is_its_masked_frame_through_the_cnn():
    """Made once for the training set, the slot images give each valid slot the embedding of its
    own masked frame, bit for bit (the layout a convolution sees is kept); empty slots have none."""
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (5, 128, 128, 3), dtype=np.uint8)
    masks = rng.random((5, 4, 128, 128)) > 0.6
    masks[:, 3] = False
    examples = {
        "proprio": rng.normal(size=(5, 2)).astype(np.float32),
        "slots": rng.normal(size=(5, 4, 5)).astype(np.float32),
        "rgb": rgb,
        "masks": masks,
    }
    torch.manual_seed(0)
    policy = build_policy("scratch_slots", examples, PolicyConfig(scratch_image_size=64, scratch_width=8))
    valid, images = policy.slot_images(policy.pixels({k: torch.from_numpy(v) for k, v in examples.items()}))
    assert valid.tolist() == [[True, True, True, False]] * 5
    masked = np.stack([rgb[f] * masks[f, k][..., None].astype(np.uint8) for f in range(5) for k in range(3)])
    with torch.no_grad():
        direct = policy.encoder(torch.from_numpy(masked).permute(0, 3, 1, 2).float() / 255.0)
        assert torch.equal(policy.encoder(images), direct)
