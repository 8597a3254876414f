"""What a rollout's policy sees: an observer per kind of representation turns the observations of
episodes stepped side by side into the method's policy inputs, one row per episode, the same
inputs its training frames gave. Each kind's ``encode_demos`` builds its own
(:mod:`pocr_bench.learn.kinds`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .inputs import policy_inputs, randomised_headings, state_features

if TYPE_CHECKING:  # a Method names its kind, whose observers and inputs these are
    from .method import Method


class Observer:
    """The shared part: the frames stacked, the kind's arrays, then proprioception and the
    keyframes reached, into the policy's inputs. Subclasses say what the kind makes of frames."""

    def __init__(self, method: Method, proprio_kind: str = "gripper"):
        self.method, self.proprio_kind = method, proprio_kind

    def __call__(
        self, observations: list[dict], keyframes_done: list[int], envs: list, bindings: list, oracle=None
    ) -> tuple[dict[str, np.ndarray], list]:
        """Observation i is of the episode in ``envs[i]``, which has reached ``keyframes_done[i]``
        keyframes and bound its previous frame as ``bindings[i]`` (None at its start). Returns
        the policy inputs, row i for episode i, and each frame's where decisions (None for
        methods without slots). ``oracle``: a replay's part of the where pipeline replaced by the
        ground truth (:class:`pocr_bench.learn.replay.Oracle`), for every frame."""
        rgb = np.stack([obs["rgb"] for obs in observations]) if "rgb" in observations[0] else None
        arrays, frames = self.arrays(rgb, observations, envs, bindings, oracle)
        proprio = np.stack([obs["proprio"] for obs in observations])
        inputs = policy_inputs(self.method, arrays, rgb, proprio, np.array(keyframes_done), self.proprio_kind)
        return inputs, frames

    def arrays(self, rgb, observations: list[dict], envs: list, bindings: list, oracle) -> tuple[dict, list]:
        """The kind's arrays of the frames ``rgb``, and each frame's where decisions."""
        raise NotImplementedError


class StateObserver(Observer):
    """The ceiling: the poses of the training task's objects, read from the simulator (so the
    distractors a variant adds stay unseen)."""

    def __init__(self, method: Method, task, proprio_kind: str = "gripper"):
        super().__init__(method, proprio_kind)
        self.names, self.headings = task.object_names, randomised_headings(task)

    def arrays(self, rgb, observations, envs, bindings, oracle):
        poses = np.stack(
            [np.stack([np.concatenate(env.get_object_pose(name)) for name in self.names]) for env in envs]
        )
        return {"features": state_features(poses, self.headings)}, [None] * len(observations)


class SlotObserver(Observer):
    """Object slots through the task's fitted where + what pipeline, each episode's binding
    carried from its previous step; the frames of all episodes encoded in one call."""

    def __init__(self, method: Method, representation, proprio_kind: str = "gripper"):
        super().__init__(method, proprio_kind)
        self.representation = representation

    def arrays(self, rgb, observations, envs, bindings, oracle):
        seg = np.stack([obs["seg"] for obs in observations])
        swapped = oracle.where_inputs(self.representation, seg, envs) if oracle is not None else {}
        return self.representation.observe(rgb, seg, bindings, **swapped)


class FlatObserver(Observer):
    """A frozen encoder's embedding of each whole frame."""

    def __init__(self, method: Method, encoder, proprio_kind: str = "gripper"):
        super().__init__(method, proprio_kind)
        self.encoder = encoder

    def arrays(self, rgb, observations, envs, bindings, oracle):
        return {"features": self.encoder.encode(rgb).numpy()}, [None] * len(observations)


class FrameObserver(Observer):
    """The frame itself, for a policy that trains its own CNN on it (Scratch)."""

    def arrays(self, rgb, observations, envs, bindings, oracle):
        return {}, [None] * len(observations)
