"""One rollout loop for every method: observe, represent, act, until success or the keyframe limit.

Each step the policy sees the current observation through the same representation as in
training (for slot methods: the task's fitted screening and reference slots, binding online).
Evaluation seeds are fixed and shared by all methods.
"""

from __future__ import annotations

import numpy as np
import torch

from .train import decode_action, slot_inputs

EVAL_SEED_BASE = 1_000_000  # disjoint from collection seeds (S * 100000 + j for S < 10)


def evaluation_seeds(count: int) -> list[int]:
    return [EVAL_SEED_BASE + i for i in range(count)]


class Observer:
    """Turns an observation into a policy input, for slot or flat representations."""

    def __init__(self, method, representation=None, encoder=None):
        self.method, self.representation, self.encoder = method, representation, encoder

    def new_episode(self):
        if self.representation is not None:
            self.representation.new_episode()

    def __call__(self, obs) -> np.ndarray:
        if self.method.representation == "slots":
            slots = self.representation.step(obs["rgb"], obs["seg"])
            return slot_inputs(slots["embeddings"], slots["locations"], slots["valid"])
        return self.encoder.encode(obs["rgb"][None]).numpy()[0]


@torch.no_grad()
def rollout_success(env, policy, observer: Observer, seeds: list[int]) -> float:
    successes = 0
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        observer.new_episode()
        for _ in range(env.task.max_keyframes):
            x = torch.from_numpy(observer(obs)[None].astype(np.float32))
            prediction = policy(x, torch.from_numpy(obs["proprio"][None])).numpy()[0]
            obs, _, terminated, truncated, info = env.step(decode_action(prediction))
            if terminated or truncated:
                break
        successes += bool(info["success"])
    return successes / len(seeds)
