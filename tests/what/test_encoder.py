"""The frozen encoders: official checkpoints loaded through the real code path, the input
conventions, batching and numerics."""

import re

import numpy as np
import pytest
import torch

from pocr_bench.errors import UsageError
from pocr_bench.learn.representations import SlotConfig
from pocr_bench.registry import ENCODERS
from pocr_bench.what import build_encoder, effective_numerics
from pocr_bench.what import encoder as base
from pocr_bench.what.efficientnet import load_effnet
from pocr_bench.what.encoder import BF16_MIN_COSINE, Numerics, bf16_probe
from pocr_bench.what.liv import CLIP_MEAN, CLIP_STD
from pocr_bench.what.resnet import IMAGENET_MEAN, IMAGENET_STD
from pocr_bench.where.pipeline import WhereConfig

from .images import batch, golden_image


@pytest.mark.parametrize("name", ["imagenet", "r3m", "liv"])
def test_official_checkpoint_loads_exactly(official_dir, name):
    root, expected = official_dir
    encoder = build_encoder(name, weights_dir=root, device="cpu")
    loaded = encoder.net.state_dict()
    assert set(loaded) == set(expected[name])
    for key, value in expected[name].items():
        assert torch.equal(loaded[key], value), key
    assert encoder.name == name and encoder.output_dim == ENCODERS.get(name).output_dim
    out = encoder.encode(batch())
    assert out.shape == (2, ENCODERS.get(name).output_dim) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    encoder.train()  # a parent module switching to training must not unfreeze BatchNorm
    assert not encoder.training


def test_input_conventions(official_dir):
    root, _ = official_dir
    rng = np.random.default_rng(3)
    square = (
        torch.from_numpy(rng.integers(0, 256, (1, 224, 224, 3), dtype=np.uint8)).permute(0, 3, 1, 2).float()
    )
    imagenet_mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    imagenet_std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)

    r3m = build_encoder("r3m", weights_dir=root, device="cpu")
    # 224×224 input: only normalised, no resize or crop.
    assert torch.allclose(r3m.preprocess(square), (square / 255 - imagenet_mean) / imagenet_std, atol=1e-6)
    # Other sizes: resize the shorter side to 256 and centre-crop 224.
    wide = torch.zeros(1, 3, 64, 128)
    wide[..., :, :32] = 255.0  # the left quarter is cropped away by a centre crop
    assert r3m.preprocess(wide).shape == (1, 3, 224, 224)
    assert torch.allclose(
        r3m.preprocess(wide), (0 - imagenet_mean) / imagenet_std * torch.ones(1, 3, 224, 224), atol=1e-5
    )

    liv = build_encoder("liv", weights_dir=root, device="cpu")
    clip = (square / 255 - torch.tensor(CLIP_MEAN).view(1, 3, 1, 1)) / torch.tensor(CLIP_STD).view(1, 3, 1, 1)
    assert torch.allclose(liv.preprocess(square), clip, atol=1e-6)
    assert liv.preprocess(wide).shape == (1, 3, 224, 224)

    imagenet = build_encoder("imagenet", weights_dir=root, device="cpu")
    assert torch.allclose(
        imagenet.preprocess(square), (square / 255 - imagenet_mean) / imagenet_std, atol=1e-6
    )
    # A plain resize keeps the whole (wide) image: the white left quarter survives.
    assert imagenet.preprocess(wide)[0, :, :, :40].mean() > 1.5

    effnet = load_effnet("cpu")
    assert torch.allclose(effnet.preprocess(square), square / 255 * 2 - 1, atol=1e-6)


def test_unknown_encoder_lists_names():
    with pytest.raises(UsageError) as error:
        build_encoder("vip")
    message = str(error.value)
    assert "\n" not in message and all(name in message for name in ENCODERS.names())


def test_none_encoder():
    encoder = build_encoder("none", device="cpu")
    out = encoder.encode(batch(3))
    assert encoder.output_dim == 0 and out.shape == (3, 0)


@pytest.mark.parametrize("name", ["effnet", "liv"])
def test_encoding_is_invariant_to_batching(official_dir, name):
    root, _ = official_dir
    encoder = build_encoder(name, weights_dir=root, device="cpu")
    images = batch(6, 48, 56, seed=5)
    whole = encoder.encode(images)
    order = np.random.default_rng(0).permutation(6)
    parts = torch.cat([encoder.encode(images[order[:2]]), encoder.encode(images[order[2:]])])
    assert torch.allclose(parts, whole[order], atol=1e-4)


def test_encode_accepts_tensors_and_empty_batches():
    encoder = load_effnet("cpu")
    images = batch(2)
    assert torch.allclose(encoder.encode(torch.from_numpy(images)), encoder.encode(images))
    mixed = [images[0], images[1, :40, :50], images[1]]  # a list of images of different sizes
    assert torch.allclose(encoder.encode(mixed)[[0, 2]], encoder.encode(images), atol=1e-4)
    assert encoder.encode(np.zeros((0, 32, 32, 3), np.uint8)).shape == (0, 1280)
    with pytest.raises(ValueError):
        encoder.encode(np.zeros((2, 32, 32), np.uint8))


def _slot_like_images():
    """Whole frames, a masked slot (one object on black, as the slot encoder sees it), noise."""
    golden = golden_image()
    slot = golden * (np.abs(np.mgrid[0:96, 0:128][0] - 45) < 15)[..., None].astype(np.uint8)
    return np.stack([golden, slot, *batch(4, 96, 128, seed=3)])


@pytest.mark.parametrize(
    "numerics",
    [
        Numerics(channels_last=True),
        Numerics(batch_size=8),
        Numerics(fold_batchnorm=True),
        Numerics(channels_last=True, batch_size=8, fold_batchnorm=True),
    ],
)
def test_fp32_numerics_match_the_reference_and_leave_the_shared_encoder_alone(numerics):
    exact = build_encoder("effnet", device="cpu")
    other = build_encoder("effnet", device="cpu", numerics=numerics)
    assert other is not exact and other.numerics == numerics and exact.numerics == Numerics()
    assert other.batch_size == numerics.batch_size and exact.batch_size == 64
    images = _slot_like_images()
    before = exact.encode(images)
    cosine = torch.nn.functional.cosine_similarity(other.encode(images), before)
    assert cosine.min().item() >= 0.99999, cosine
    # The shared reference encoder is untouched by the other one (its layout and its results).
    assert torch.equal(exact.encode(images), before)
    assert exact.net._conv_stem.weight.is_contiguous()
    layout = torch.channels_last if numerics.channels_last else torch.contiguous_format
    assert other.net._conv_stem.weight.is_contiguous(memory_format=layout)
    assert isinstance(other.net._bn0, torch.nn.Identity) == numerics.fold_batchnorm
    assert isinstance(exact.net._bn0, torch.nn.BatchNorm2d)


def test_the_bf16_probe_holds_masked_slots():
    probe = bf16_probe()
    assert probe.dtype == np.uint8 and probe.shape[1:] == (128, 128, 3) and len(probe) >= 8
    shown = (probe > 0).any(-1).mean((1, 2))  # each slot: one object on black
    assert (shown > 0).all() and (shown < 0.5).all(), shown


def test_bf16_is_accepted_exactly_where_it_measures_close_to_fp32(fresh_effnets):
    """On this machine's CPU, whichever kind it is: the encoder's verdict is the measurement's."""
    probe = bf16_probe()
    exact = build_encoder("effnet", device="cpu")
    cosine = exact.bf16_agreement(probe)
    assert 0.9 < cosine < 1.0  # the autocast did run, at the lower precision
    if cosine >= BF16_MIN_COSINE:
        reduced = build_encoder("effnet", device="cpu", numerics=Numerics("bf16"))
        assert reduced.numerics.precision == "bf16"
        assert not torch.equal(reduced.encode(probe), exact.encode(probe))
    else:
        refusal = re.escape(f"only {cosine:.4f} to fp32, below 0.999; use --set what.precision=fp32")
        with pytest.raises(UsageError, match=refusal):
            build_encoder("effnet", device="cpu", numerics=Numerics("bf16"))
    assert exact.numerics == Numerics()  # the shared reference encoder is left as it was


@pytest.mark.parametrize("native", [True, False], ids=["native-bf16", "emulated-bf16"])
@pytest.mark.parametrize("cosine", [0.9995, 0.972])
def test_the_bf16_verdict_follows_the_measurement_on_either_kind_of_cpu(
    monkeypatch, fresh_effnets, native, cosine
):
    monkeypatch.setattr(base, "native_bf16", lambda device: native)
    monkeypatch.setattr(base.Encoder, "bf16_agreement", lambda self, images: cosine)
    if cosine >= BF16_MIN_COSINE:
        assert build_encoder("effnet", device="cpu", numerics=Numerics("bf16")).numerics.precision == "bf16"
        return
    kind = "native" if native else "emulated"
    with pytest.raises(UsageError, match=rf"this cpu \({kind} bfloat16\).*only 0\.9720 to fp32"):
        build_encoder("effnet", device="cpu", numerics=Numerics("bf16"))


def test_unknown_numerics_are_refused():
    with pytest.raises(UsageError, match="unknown precision 'fp8': choose one of fp32, bf16"):
        build_encoder("effnet", device="cpu", numerics=Numerics("fp8"))
    with pytest.raises(UsageError, match="encoder batch size 0: must be at least 1"):
        build_encoder("effnet", device="cpu", numerics=Numerics(batch_size=0))


def test_a_sweep_wide_numerics_setting_applies_where_it_means_something():
    """Folding BatchNorm applies to the encoders that fold theirs; an encoder without output has
    nothing to compute. So `--set what.fold_batchnorm=true` runs on a sweep with `none` and
    ResNet "what"s, and their caches are those of the reference."""
    fast = Numerics(batch_size=4, fold_batchnorm=True)
    assert build_encoder("none", numerics=fast).numerics == Numerics()
    assert effective_numerics("effnet", fast) == fast
    assert effective_numerics("r3m", fast) == Numerics(batch_size=4)
    assert effective_numerics("none", fast) == Numerics()
    where = WhereConfig("gt")
    assert SlotConfig(where, "none", numerics=fast).key() == SlotConfig(where, "none").key()
    assert SlotConfig(where, "scratch", numerics=fast).key() == SlotConfig(where, "scratch").key()
    assert SlotConfig(where, "effnet", numerics=fast).key() != SlotConfig(where, "effnet").key()
