"""Scratch's CNN: trained from scratch, unlike the frozen encoders."""

import torch

from pocr_bench.what.scratch import ScratchCNN

from .images import batch


def test_scratch_cnn_trains_and_encodes():
    torch.manual_seed(0)
    net = ScratchCNN(output_dim=32, image_size=64)
    assert net.output_dim == 32
    images = torch.rand(3, 3, 80, 96)
    out = net(images)
    assert out.shape == (3, 32)
    out.sum().backward()
    assert all(p.grad is not None for p in net.parameters())
    net.train()
    assert net.training  # trainable, unlike the frozen encoders
    encoded = net.encode(batch(2))
    assert encoded.shape == (2, 32) and not encoded.requires_grad
    assert torch.allclose(
        encoded, net(torch.from_numpy(batch(2)).permute(0, 3, 1, 2).float() / 255), atol=1e-5
    )
