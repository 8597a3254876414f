"""A toy plugin: a colour encoder, a mean-pooling slot policy, a method that uses both, and a task.

Its parts register with the same decorators as pocr-bench's own; ``METHODS`` and ``TASKS`` are
read when the plugin loads.
"""

from pathlib import Path

import torch

from pocr_bench.bench.methods import Method
from pocr_bench.learn.policies import Policy, mlp
from pocr_bench.registry import POLICIES
from pocr_bench.what.encoder import Encoder, Numerics, register_encoder


@register_encoder
class ColourStatistics(Encoder):
    """Each masked image's mean and spread of red, green and blue: no weights to load."""

    name = "toy-colour"
    output_dim = 6

    @classmethod
    def build(cls, weights_dir=None, device=None, numerics: Numerics = Numerics()):
        return cls().with_numerics(numerics)

    def preprocess(self, x):
        return x / 255.0

    def embed(self, x):
        return torch.cat([x.mean((2, 3)), x.std((2, 3))], dim=1)


@POLICIES.register("toy_mean_slots", inputs=("slots", "proprio"))
class MeanSlots(Policy):
    """The slots averaged, then an MLP: order-free, as the paper's attention is, but simpler."""

    def __init__(self, examples, config, frozen_dim=0, pca_dims=0):
        super().__init__(examples, config, frozen_dim, pca_dims)
        self.head = mlp(self.slot_dim + self.proprio_dim, config.hidden)

    def predict(self, x):
        return self.head(torch.cat([x["slots"].mean(1), x["proprio"]], dim=1))


METHODS = [Method("toy/gt-colour", "slots", "toy-colour", where="gt", policy="toy_mean_slots")]
TASKS = Path(__file__).parent / "tasks"
