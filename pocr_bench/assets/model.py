"""Backend-neutral description of a procedurally generated object.

An :class:`AssetModel` is what both simulators build from: links with visual meshes and
collision primitives, joints, named regions (for ``inside`` conditions) and named points
(for example a spout tip). :mod:`pocr_bench.assets.urdf` writes it to URDF + OBJ files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

RGBA = tuple[float, float, float, float]


@dataclass
class Visual:
    mesh: trimesh.Trimesh
    color: RGBA
    # Visuals marked primary take the object's colour from the task file (and colour variations).
    primary: bool = True


@dataclass
class Collision:
    """A collision primitive in its link's frame: box (full extents), sphere, cylinder (z axis) or convex mesh."""

    kind: str
    size: tuple[float, ...] = ()
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mesh: trimesh.Trimesh | None = None


@dataclass
class Joint:
    """A revolute joint attaching a link to its parent; ``origin`` is in the parent's frame."""

    parent: str
    origin: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float


@dataclass
class Link:
    name: str
    mass: float
    visuals: list[Visual] = field(default_factory=list)
    collisions: list[Collision] = field(default_factory=list)
    joint: Joint | None = None


@dataclass
class Region:
    """An axis-aligned box in a link's frame, e.g. a bin's interior."""

    link: str
    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def contains(self, local_point: np.ndarray, above: bool = False) -> bool:
        """Whether a point in the link's frame is inside the box (or anywhere over its footprint)."""
        high = np.array(self.high, dtype=float)
        if above:
            high[2] = np.inf
        return bool(np.all(local_point >= self.low) and np.all(local_point <= high))


@dataclass
class AssetModel:
    kind: str
    links: list[Link]
    # Radius of the object's footprint on the table, used for non-overlapping spawns.
    footprint_radius: float
    regions: dict[str, Region] = field(default_factory=dict)
    points: dict[str, tuple[str, tuple[float, float, float]]] = field(default_factory=dict)
    fixed_base: bool = False

    @property
    def link_names(self) -> list[str]:
        return [link.name for link in self.links]

    @property
    def joint_names(self) -> list[str]:
        return [link.name for link in self.links if link.joint is not None]

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)


def centre_of(model: AssetModel) -> np.ndarray:
    """Centre of the base link's drawn geometry, in the object frame: the point ``inside`` tests."""
    bounds = np.vstack([v.mesh.bounds for v in model.links[0].visuals])
    return (bounds.min(0) + bounds.max(0)) / 2
