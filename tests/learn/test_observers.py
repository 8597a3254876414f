"""The observers: a rollout's frames, side by side, become the same inputs training gave."""

import numpy as np
import torch

from pocr_bench.bench.methods import get_method
from pocr_bench.learn.inputs import policy_inputs
from pocr_bench.learn.observers import FlatObserver, FrameObserver


class _Encoder:
    def encode(self, rgb):
        return torch.from_numpy(rgb.reshape(len(rgb), -1)[:, :4].astype(np.float32))


def _observations(count):
    rng = np.random.default_rng(0)
    return [
        {"rgb": rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), "proprio": rng.random(8, dtype=np.float32)}
        for _ in range(count)
    ]


def test_a_flat_observer_encodes_each_frame_into_the_inputs_training_gives():
    method, observations = get_method("effnet"), _observations(3)
    inputs, frames = FlatObserver(method, _Encoder())(observations, [0, 2, 1], [None] * 3, [None] * 3)
    rgb = np.stack([o["rgb"] for o in observations])
    expected = policy_inputs(
        method,
        {"features": _Encoder().encode(rgb).numpy()},
        rgb,
        np.stack([o["proprio"] for o in observations]),
        np.array([0, 2, 1]),
    )
    assert frames == [None, None, None] and set(inputs) == set(expected)
    for key in expected:
        np.testing.assert_array_equal(inputs[key], expected[key])


def test_a_frame_observer_hands_the_frames_to_the_policy_s_own_cnn():
    observations = _observations(2)
    inputs, frames = FrameObserver(get_method("scratch"))(observations, [1, 1], [None] * 2, [None] * 2)
    np.testing.assert_array_equal(inputs["rgb"], np.stack([o["rgb"] for o in observations]))
    assert frames == [None, None] and inputs["proprio"][:, -1].tolist() == [1, 1]
