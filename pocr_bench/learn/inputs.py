"""A method's policy input, assembled the same way from a cached dataset and from one live frame.

Training calls :func:`policy_inputs` on the arrays of every stored frame; the rollout loop calls
it on one observation (a batch of one), so a policy can never see a different input at
evaluation than in training.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:  # a Method names its kind, whose observers and inputs these are
    from .method import Method


def slot_vectors(embeddings: np.ndarray, locations: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(..., k, D), (..., k, L), (..., k) -> (..., k, D + L + 1): embedding, location, valid flag."""
    return np.concatenate([embeddings, locations, valid[..., None].astype(np.float32)], axis=-1)


def keyframes_done(episodes: np.ndarray, is_keyframe: np.ndarray) -> np.ndarray:
    """For each stored frame, how many keyframes its episode has reached so far (the frame included)."""
    done = np.zeros(len(episodes), dtype=np.float32)
    for episode in np.unique(episodes):
        frames = episodes == episode
        done[frames] = np.cumsum(is_keyframe[frames])
    return done


def proprioception(proprio: np.ndarray, keyframes: np.ndarray, kind: str = "gripper") -> np.ndarray:
    """(N, 8) observed proprioception (end-effector xyz, quaternion xyzw, finger opening) and the
    keyframes reached so far -> the policy's proprioceptive input: the finger opening (kind
    "gripper") or the pose too ("pose+gripper"), then the keyframe count."""
    proprio = np.asarray(proprio, dtype=np.float32)
    kept = proprio[:, 7:8] if kind == "gripper" else proprio
    return np.concatenate([kept, np.asarray(keyframes, dtype=np.float32).reshape(-1, 1)], axis=1)


def state_features(object_poses: np.ndarray, headings: tuple[bool, ...]) -> np.ndarray:
    """(N, objects, 7) poses (xyz, quaternion xyzw) -> the ``state`` ceiling's input: every
    object's position, plus the cosine and sine of its heading where ``headings`` says the task
    randomises it.

    Why not the whole rotation: the headings the task never varies stay within a wobble of a
    constant, which standardisation magnifies (measured in reports/learning-stack.md).
    """
    poses = np.asarray(object_poses, dtype=np.float64)
    parts = []
    for i, heading in enumerate(headings):
        parts.append(poses[:, i, :3])
        if heading:
            x_axis = Rotation.from_quat(poses[:, i, 3:7]).apply([1.0, 0.0, 0.0])
            yaw = np.arctan2(x_axis[:, 1], x_axis[:, 0])
            parts.append(np.stack([np.cos(yaw), np.sin(yaw)], axis=1))
    return np.concatenate(parts, axis=1).astype(np.float32)


def randomised_headings(task) -> tuple[bool, ...]:
    """For each of the task's objects, whether an episode draws its heading: its own spawn's yaw
    range, or the whole task's, has a nonzero width."""
    whole = task.placement.yaw_deg[1] > task.placement.yaw_deg[0]
    return tuple(whole or o.spawn.yaw_deg[1] > o.spawn.yaw_deg[0] for o in task.objects)


def policy_inputs(
    method: Method,
    representation: dict[str, np.ndarray],
    rgb: np.ndarray,
    proprio: np.ndarray,
    keyframes: np.ndarray,
    proprio_kind: str = "gripper",
) -> dict[str, np.ndarray]:
    """Batch-first policy inputs (see :mod:`pocr_bench.learn.policies`) from a representation's arrays.

    ``representation`` holds a flat method's ``features`` (for ``state``: the object poses of
    :func:`state_features`) or a slot method's ``embeddings``, ``locations``, ``valid`` (and
    ``masks`` or ``crops`` for the "what"s trained with the policy); ``rgb`` is the frames, used
    only by methods that learn from pixels. ``keyframes`` (how many keyframes were reached so
    far) joins the proprioception, as the keyframe timestep does in ARM and its successors: at
    the moment the arm stops on a keyframe the frame looks just like the frames before it, which
    lead to that keyframe, and only the count tells the next one apart.
    """
    return {"proprio": proprioception(proprio, keyframes, proprio_kind)} | method.kind.policy_arrays(
        representation, rgb
    )
