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


def policy_inputs(method, representation: dict[str, np.ndarray], rgb: np.ndarray, proprio: np.ndarray) -> dict[str, np.ndarray]:
    """Batch-first policy inputs (see :mod:`pocr_bench.policies`) from a representation's arrays.

    ``representation`` holds a flat method's ``features`` or a slot method's ``embeddings``,
    ``locations``, ``valid`` (and ``masks`` or ``crops`` for the "what"s trained with the policy);
    ``rgb`` is the frames, used only by methods that learn from pixels.
    """
    out = {"proprio": np.asarray(proprio, dtype=np.float32)}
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
