"""Write an :class:`AssetModel` to URDF + OBJ files, cached by content.

Both simulators load the same files. The cache folder is keyed by a hash of the generated
geometry, so a changed generator or parameter produces a new folder and nothing stale is read.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import trimesh

from .model import AssetModel, Collision, Link


def cache_dir() -> Path:
    root = os.environ.get("POCR_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "pocr-bench"
    )
    return Path(root)


def _obj_text(mesh) -> str:
    buffer = io.StringIO()
    for v in mesh.vertices:
        buffer.write(f"v {v[0]:.6f} {v[1]:.6f} {v[2]:.6f}\n")
    for f in mesh.faces + 1:
        buffer.write(f"f {f[0]} {f[1]} {f[2]}\n")
    return buffer.getvalue()


def _origin(xyz, rpy) -> str:
    return (
        f'<origin xyz="{xyz[0]:.6f} {xyz[1]:.6f} {xyz[2]:.6f}" rpy="{rpy[0]:.6f} {rpy[1]:.6f} {rpy[2]:.6f}"/>'
    )


def _geometry(collision: Collision, mesh_file: str | None) -> str:
    if collision.kind == "box":
        return f'<box size="{collision.size[0]:.6f} {collision.size[1]:.6f} {collision.size[2]:.6f}"/>'
    if collision.kind == "sphere":
        return f'<sphere radius="{collision.size[0]:.6f}"/>'
    if collision.kind == "cylinder":
        return f'<cylinder radius="{collision.size[0]:.6f}" length="{collision.size[1]:.6f}"/>'
    return f"<mesh filename={quoteattr(mesh_file)}/>"


def link_inertia(link: Link) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre and diagonal inertia of a solid box spanning the link's collision geometry:
    coarse but stable, and what every simulator is given."""
    meshes = _collision_bounds_meshes(link.collisions)
    # Static links get a nominal mass too: simulators warn about links without one.
    mass = link.mass if link.mass > 0 else 1.0
    points = np.vstack([m.bounds for m in meshes]) if meshes else np.zeros((2, 3))
    extent = np.maximum(points.max(0) - points.min(0), 0.01)
    centre = (points.max(0) + points.min(0)) / 2
    inertia = (
        mass
        / 12
        * np.array(
            [
                extent[1] ** 2 + extent[2] ** 2,
                extent[0] ** 2 + extent[2] ** 2,
                extent[0] ** 2 + extent[1] ** 2,
            ]
        )
    )
    return mass, centre, inertia


def _inertia(link: Link) -> str:
    mass, centre, (ix, iy, iz) = link_inertia(link)
    return (
        f'<inertial>{_origin(centre, (0, 0, 0))}<mass value="{mass:.6f}"/>'
        f'<inertia ixx="{ix:.8f}" ixy="0" ixz="0" iyy="{iy:.8f}" iyz="0" izz="{iz:.8f}"/></inertial>'
    )


def _collision_bounds_meshes(collisions: list[Collision]):
    meshes = []
    for c in collisions:
        if c.kind == "mesh":
            meshes.append(c.mesh)
            continue
        if c.kind == "box":
            m = trimesh.creation.box(extents=c.size)
        elif c.kind == "sphere":
            m = trimesh.creation.icosphere(radius=c.size[0], subdivisions=1)
        else:
            m = trimesh.creation.cylinder(radius=c.size[0], height=c.size[1], sections=8)
        transform = trimesh.transformations.euler_matrix(*c.rpy, axes="sxyz")
        transform[:3, 3] = c.xyz
        m.apply_transform(transform)
        meshes.append(m)
    return meshes


def render_files(model: AssetModel, name: str) -> dict[str, str]:
    """The URDF text and the OBJ files it refers to, as {relative path: text}."""
    files: dict[str, str] = {}
    links_xml, joints_xml = [], []
    for link in model.links:
        parts = []
        for i, visual in enumerate(link.visuals):
            mesh_file = f"{link.name}_visual_{i}.obj"
            files[mesh_file] = _obj_text(visual.mesh)
            rgba = " ".join(f"{c:.4f}" for c in visual.color)
            parts.append(
                f'<visual>{_origin((0, 0, 0), (0, 0, 0))}<geometry><mesh filename="{mesh_file}"/></geometry>'
                f'<material name="{link.name}_{i}"><color rgba="{rgba}"/></material></visual>'
            )
        for i, collision in enumerate(link.collisions):
            mesh_file = None
            if collision.kind == "mesh":
                mesh_file = f"{link.name}_collision_{i}.obj"
                files[mesh_file] = _obj_text(collision.mesh.convex_hull)
            parts.append(
                f"<collision>{_origin(collision.xyz, collision.rpy)}<geometry>"
                f"{_geometry(collision, mesh_file)}</geometry></collision>"
            )
        parts.append(_inertia(link))
        links_xml.append(f'<link name="{link.name}">{"".join(parts)}</link>')
        if link.joint is not None:
            j = link.joint
            joints_xml.append(
                f'<joint name="{link.name}" type="revolute"><parent link="{j.parent}"/><child link="{link.name}"/>'
                f'{_origin(j.origin, (0, 0, 0))}<axis xyz="{j.axis[0]} {j.axis[1]} {j.axis[2]}"/>'
                f'<limit lower="{j.lower}" upper="{j.upper}" effort="0" velocity="10"/>'
                '<dynamics damping="0.0" friction="0.0"/></joint>'
            )
    files["model.urdf"] = (
        f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(links_xml + joints_xml) + "\n</robot>\n"
    )
    return files


def write_urdf(model: AssetModel, name: str) -> Path:
    """Write the model's files into the cache (atomically) and return the URDF path."""
    files = render_files(model, name)
    digest = hashlib.sha256()
    for path in sorted(files):
        digest.update(path.encode())
        digest.update(files[path].encode())
    target = cache_dir() / "assets" / f"{name}-{digest.hexdigest()[:16]}"
    if not (target / "model.urdf").exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".tmp-", dir=target.parent))
        for path, text in files.items():
            (staging / path).write_text(text)
        try:
            staging.rename(target)
        except OSError:
            # Another process wrote the same content first; its copy is identical.
            shutil.rmtree(staging, ignore_errors=True)
    return target / "model.urdf"
