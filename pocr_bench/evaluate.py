"""One rollout loop for every method: observe, represent, act, until success or the keyframe limit.

Each step the policy sees the current observation through the same representation as in
training (for slot methods: the task's fitted screening and reference slots, binding online).
Evaluation seeds are fixed and shared by all methods.
"""

from __future__ import annotations

import numpy as np
import torch

from .inputs import policy_inputs
from .train import decode_action

EVAL_SEED_BASE = 1_000_000  # disjoint from collection seeds (S * 100000 + j for S < 10)


def evaluation_seeds(count: int) -> list[int]:
    return [EVAL_SEED_BASE + i for i in range(count)]


class Observer:
    """Turns an observation into a method's policy input (a batch of one).

    Slot methods go through the task's fitted where + what pipeline with binding carried from
    step to step; flat methods through their frozen encoder; Scratch sees the raw frame.
    """

    def __init__(self, method, representation=None, encoder=None):
        self.method, self.representation, self.encoder = method, representation, encoder
        self.last_frame = None  # the where pipeline's decisions for the latest observation

    def new_episode(self):
        if self.representation is not None:
            self.representation.new_episode()

    def __call__(self, obs, keyframes_done: int) -> dict[str, np.ndarray]:
        rgb = obs["rgb"][None]
        if self.method.representation == "slots":
            slots = self.representation.step(obs["rgb"], obs["seg"])
            self.last_frame = slots.pop("frame")
            arrays = {key: value[None] for key, value in slots.items()}
        elif self.encoder is not None:
            arrays = {"features": self.encoder.encode(rgb).numpy()}
        else:
            arrays = {}
        return policy_inputs(self.method, arrays, rgb, obs["proprio"][None], np.array([keyframes_done]))


@torch.no_grad()
def rollout_success(env, policy, observer: Observer, seeds: list[int]) -> float:
    successes = 0
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        observer.new_episode()
        policy.reset()
        for step in range(env.task.max_keyframes):
            inputs = {key: torch.from_numpy(np.ascontiguousarray(value)) for key, value in observer(obs, step).items()}
            prediction = policy.act(inputs).numpy()[0]
            obs, _, terminated, truncated, info = env.step(decode_action(prediction))
            if terminated or truncated:
                break
        successes += bool(info["success"])
    return successes / len(seeds)
