"""A method's policy input, assembled the same way from a cached dataset and from one live frame.

Training calls :func:`policy_inputs` on the arrays of every stored frame; the rollout loop calls
it on one observation (a batch of one), so a policy can never see a different input at
evaluation than in training.
"""

from __future__ import annotations

import numpy as np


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


def policy_inputs(method, representation: dict[str, np.ndarray], rgb: np.ndarray, proprio: np.ndarray, keyframes: np.ndarray) -> dict[str, np.ndarray]:
    """Batch-first policy inputs (see :mod:`pocr_bench.policies`) from a representation's arrays.

    ``representation`` holds a flat method's ``features`` or a slot method's ``embeddings``,
    ``locations``, ``valid`` (and ``masks`` or ``crops`` for the "what"s trained with the policy);
    ``rgb`` is the frames, used only by methods that learn from pixels. ``keyframes`` (how many
    keyframes were reached so far) joins the proprioception, as the keyframe timestep does in ARM
    and its successors: at the moment the arm stops on a keyframe the frame looks just like the
    frames before it, which lead to that keyframe, and only the count tells the next one apart.
    """
    progress = np.asarray(keyframes, dtype=np.float32).reshape(-1, 1)
    out = {"proprio": np.concatenate([np.asarray(proprio, dtype=np.float32), progress], axis=1)}
    if method.representation == "flat":
        if method.what == "scratch":
            out["rgb"] = rgb
        else:
            out["features"] = representation["features"]
        return out
    out["slots"] = slot_vectors(representation["embeddings"], representation["locations"], representation["valid"])
    if "masks" in representation:
        out["rgb"], out["masks"] = rgb, representation["masks"]
    if "crops" in representation:
        out["crops"] = representation["crops"]
    return out
