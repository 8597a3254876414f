"""A small CNN trained from scratch together with the policy (the no-pre-training baseline)."""

from __future__ import annotations

import torch
from torch import nn

from .encoder import Encoder, resize

# C2F-ARM's convolution blocks (the paper's Scratch): LeakyReLU of this slope, He-initialised.
LEAKY_SLOPE = 0.02


class ScratchCNN(Encoder):
    """Four stride-2 convolutions with LeakyReLU (``width`` to 8 x ``width`` channels), global
    average pooling and a linear layer.

    The convolutions are He-initialised for their LeakyReLU, with zero biases. Why: PyTorch's
    default initialisation shrinks each layer's activations, and with no normalisation layer the
    embedding barely varied from frame to frame (across-frame std 1e-4 against 1e-2), so one
    seed in three stayed at the loss of ignoring the image (reports/diagnosis/scratch-init.md).

    `forward` takes float NCHW images in 0..1 (resized to `image_size` when they differ) and keeps
    gradients; `encode` takes uint8 (N, H, W, 3) images like every other encoder.
    """

    name = "scratch"
    frozen = False

    def __init__(self, output_dim: int = 256, image_size: int = 128, width: int = 32):
        super().__init__()
        self.output_dim = int(output_dim)
        self.image_size = int(image_size)
        channels = (3, width, 2 * width, 4 * width, 8 * width)
        layers = []
        for i, (cin, cout) in enumerate(zip(channels[:-1], channels[1:])):
            kernel = 5 if i == 0 else 3
            conv = nn.Conv2d(cin, cout, kernel, stride=2, padding=kernel // 2)
            nn.init.kaiming_uniform_(conv.weight, a=LEAKY_SLOPE, nonlinearity="leaky_relu")
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.LeakyReLU(LEAKY_SLOPE, inplace=True)]
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(channels[-1], self.output_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = resize(images, self.image_size)
        x = self.features(x).mean(dim=(2, 3))
        return self.head(x)

    def preprocess(self, x):
        return x / 255.0

    def embed(self, x):
        return self(x)
