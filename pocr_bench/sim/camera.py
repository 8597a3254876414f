"""The front camera shared by every backend."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Camera:
    image_size: int = 128
    eye: tuple[float, float, float] = (1.3, 0.0, 0.72)
    target: tuple[float, float, float] = (0.42, 0.0, 0.02)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_deg: float = 48.0
    near: float = 0.05
    far: float = 3.0
