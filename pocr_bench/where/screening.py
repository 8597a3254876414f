"""Foreground screening, fitted once per task from reference images (after Amir et al. 2021).

Dense descriptors of ~50 reference images (the initial frames of demos) are clustered with
k-means, k chosen by an elbow rule on the inertia curve. Each location's saliency is how far its
descriptor lies from the image's mean descriptor: background (table, floor, wall) fills most of
every frame and so sits near the mean, objects stand out. A cluster is foreground when its mean
saliency exceeds the image's in most of the images it appears in; the rest form the background
model, a small per-task artifact (centroids + flags) saved as ``.npz``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..io import atomic_path
from . import kernels

Featurizer = Callable[[np.ndarray], np.ndarray]  # (N, H, W, 3) uint8 -> (N, C, h, w) float32


def _descriptors(features: np.ndarray) -> np.ndarray:
    """(N, C, h, w) -> (N, h*w, C) unit descriptors."""
    n, c, h, w = features.shape
    flat = features.reshape(n, c, h * w).transpose(0, 2, 1)
    return flat / np.maximum(np.linalg.norm(flat, axis=2, keepdims=True), 1e-8)


def _saliency(descriptors: np.ndarray) -> np.ndarray:
    """(N, L, C) -> (N, L): cosine distance of each location from its image's mean descriptor."""
    mean = descriptors.mean(1, keepdims=True)
    mean /= np.maximum(np.linalg.norm(mean, axis=2, keepdims=True), 1e-8)
    return 1.0 - (descriptors * mean).sum(2)


def elbow(inertias: list[float], ks: list[int], gain: float = 0.15) -> int:
    """The smallest k after which one more cluster lowers the inertia by less than ``gain`` of it."""
    for i in range(len(ks) - 1):
        if inertias[i] <= 0 or (inertias[i] - inertias[i + 1]) / inertias[i] < gain:
            return ks[i]
    return ks[-1]


@dataclass
class BackgroundModel:
    centroids: np.ndarray  # (K, C) unit vectors
    foreground: np.ndarray  # (K,) bool
    fit_seconds: float = 0.0
    inertias: dict = field(default_factory=dict)

    def background_masks(self, features: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(N, C, h, w) features -> (N, H, W) bool: the cells whose nearest cluster is background,
        resized bilinearly to the frame and kept above one half."""
        n, c, h, w = features.shape
        # The nearest centroid by cosine: dividing a location's scores by its descriptor's norm
        # does not change their order, so the descriptors are not normalised.
        locations = features.reshape(n, c, h * w).transpose(1, 0, 2).reshape(c, n * h * w)
        cells = kernels.nearest_is_background(self.centroids @ locations, self.foreground).reshape(n, h, w)
        masks = np.empty((n,) + tuple(shape), dtype=bool)
        for frame, frame_cells in enumerate(cells):
            resized = cv2.resize(frame_cells, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
            np.greater(resized, 0.5, out=masks[frame])
        return masks

    def save(self, path: str | os.PathLike) -> None:
        with atomic_path(path, suffix=".npz") as staging:
            np.savez(
                staging,
                centroids=self.centroids,
                foreground=self.foreground,
                fit_seconds=self.fit_seconds,
                inertias=json.dumps(self.inertias),
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "BackgroundModel":
        with np.load(path) as data:
            return cls(
                data["centroids"],
                data["foreground"].astype(bool),
                float(data["fit_seconds"]),
                json.loads(str(data["inertias"])),
            )


def fit_background(
    images: np.ndarray,
    featurize: Featurizer,
    ks=range(2, 9),
    seed: int = 0,
    vote: float = 0.5,
    max_descriptors: int = 40_000,
) -> BackgroundModel:
    from sklearn.cluster import KMeans  # noqa: PLC0415 (start-up: scikit-learn takes 2 s; only a fit needs it)

    start = time.perf_counter()
    descriptors = _descriptors(featurize(np.asarray(images)))
    saliency = _saliency(descriptors)
    n, locations, channels = descriptors.shape
    flat = descriptors.reshape(-1, channels)
    rng = np.random.default_rng(seed)
    sample = flat[rng.choice(len(flat), size=min(len(flat), max_descriptors), replace=False)]
    ks = list(ks)
    fits = [KMeans(n_clusters=k, n_init=3, random_state=seed).fit(sample) for k in ks]
    inertias = [float(f.inertia_) for f in fits]
    chosen = fits[ks.index(elbow(inertias, ks))]
    centroids = chosen.cluster_centers_ / np.maximum(
        np.linalg.norm(chosen.cluster_centers_, axis=1, keepdims=True), 1e-8
    )
    labels = np.argmax(descriptors @ centroids.T, axis=2)  # (N, L)
    votes = np.zeros(len(centroids))
    appearances = np.zeros(len(centroids))
    for image in range(n):
        image_mean = saliency[image].mean()
        for cluster in np.unique(labels[image]):
            appearances[cluster] += 1
            votes[cluster] += saliency[image][labels[image] == cluster].mean() > image_mean
    foreground = votes > vote * np.maximum(appearances, 1)
    return BackgroundModel(
        centroids.astype(np.float32),
        foreground,
        time.perf_counter() - start,
        dict(zip(map(str, ks), inertias)),
    )


REFERENCE_IMAGES = 50  # demos whose first frame the background model is fitted on


def background_model_for(task: str, demos: list, featurize, cache_dir: Path, key: str):
    """The task's screening model, fitted once from the demos' initial frames and cached under
    ``key`` (the descriptor's name and the demo file's digest)."""
    path = cache_dir / "screening" / f"{task}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    if path.is_file():
        try:
            return BackgroundModel.load(path), path
        except (OSError, ValueError, KeyError):
            path.unlink()  # a damaged artifact is refitted
    images = np.stack([d.rgb[0] for d in demos[:REFERENCE_IMAGES]])
    model = fit_background(images, featurize)
    model.save(path)
    return model, path
