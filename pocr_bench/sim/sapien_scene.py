"""Build the task scene in SAPIEN from asset models: the part the keyframe backend and the
ManiSkill3 environments share.

Geometry comes from the same URDF + OBJ folder PyBullet loads (:func:`write_urdf`): visuals
from the written OBJ files, collision primitives and convex hulls from the same records, mass
and inertia as the URDF states them. The builders passed in may be SAPIEN's own or ManiSkill's
(which subclass them), so one function serves both.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from ..assets import AssetModel, write_urdf
from ..assets.model import Link
from ..assets.urdf import cache_dir, link_inertia
from ..io import atomic_path
from .base import DROP_MASS, DROP_RGBA, FLOOR_Z, TABLE_CENTRE, TABLE_HALF, TABLE_RGBA, drop_parking
from .geometry import quat_from_rpy, quat_multiply

FLOOR_RGBA = (0.85, 0.85, 0.85, 1.0)
CYLINDER_SECTORS = 4
ARC_POINTS = 9  # per sector: 32 around the rim, as the OBJ meshes drawn


def wxyz(quat_xyzw) -> list[float]:
    x, y, z, w = (float(v) for v in quat_xyzw)
    return [w, x, y, z]


def xyzw(quat_wxyz) -> np.ndarray:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return np.array([x, y, z, w])


def pose(sapien, pos, quat_xyzw=(0, 0, 0, 1)):
    return sapien.Pose([float(v) for v in pos], wxyz(quat_xyzw))


def unit_sector_file() -> Path:
    """An OBJ of one of CYLINDER_SECTORS equal sectors of a radius-1, length-1 cylinder along z
    (centred), the first centred on +x; placed rotated and scaled per use."""
    path = cache_dir() / "sapien" / f"unit_cylinder_sector_{CYLINDER_SECTORS}_{ARC_POINTS}.obj"
    if not path.exists():
        half = math.pi / CYLINDER_SECTORS
        angles = np.linspace(-half, half, ARC_POINTS)
        ring = [(0.0, 0.0)] + [(math.cos(a), math.sin(a)) for a in angles]
        points = np.array([(x, y, z) for z in (-0.5, 0.5) for x, y in ring])
        mesh = trimesh.Trimesh(vertices=points).convex_hull
        with atomic_path(path) as staging:
            mesh.export(staging, file_type="obj")
    return path


def add_link_geometry(sapien, builder, link: Link, folder: Path, material, inertia=None) -> list:
    """Collisions, visuals and inertia (``link_inertia``'s, unless given) of one link; returns
    the render materials of its primary visuals."""
    for i, collision in enumerate(link.collisions):
        quat = quat_from_rpy(collision.rpy)
        if collision.kind == "box":
            builder.add_box_collision(
                pose(sapien, collision.xyz, quat),
                half_size=[s / 2 for s in collision.size],
                material=material,
            )
        elif collision.kind == "sphere":
            builder.add_sphere_collision(
                pose(sapien, collision.xyz, quat), radius=collision.size[0], material=material
            )
        elif collision.kind == "cylinder":
            # PhysX keeps at most four contact points per pair of shapes, so a single cylinder
            # standing on the table rests on a square inscribed in its rim, whose sides come
            # within 0.71 r of the axis: the watering can (centre of mass 0.87 r out) tips over.
            # As four convex sectors it stands on up to sixteen points around the rim.
            radius, length = collision.size[0], collision.size[1]
            for k in range(CYLINDER_SECTORS):
                sector = quat_multiply(quat, quat_from_rpy((0.0, 0.0, 2 * math.pi * k / CYLINDER_SECTORS)))
                builder.add_convex_collision_from_file(
                    str(unit_sector_file()),
                    pose(sapien, collision.xyz, sector),
                    scale=[radius, radius, length],
                    material=material,
                )
        else:
            builder.add_convex_collision_from_file(
                str(folder / f"{link.name}_collision_{i}.obj"), material=material
            )
    primary = []
    for i, visual in enumerate(link.visuals):
        render_material = sapien.render.RenderMaterial(
            base_color=list(visual.color), roughness=0.7, metallic=0.0
        )
        builder.add_visual_from_file(str(folder / f"{link.name}_visual_{i}.obj"), material=render_material)
        if visual.primary:
            primary.append(render_material)
    mass, centre, inertia = link_inertia(link) if inertia is None else inertia
    builder.set_mass_and_inertia(mass, sapien.Pose([float(c) for c in centre]), [float(v) for v in inertia])
    return primary


def build_object(
    sapien,
    scene,
    name: str,
    model: AssetModel,
    friction: float,
    initial_position=(0.0, 0.0, 0.0),
    folder: Path | None = None,
    inertias: dict | None = None,
):
    """One task object as a rigid actor (one link) or an articulation (hinged links), from the
    mesh files in ``folder`` (written for the model when not given) and the links' inertias
    (``link_inertia``'s of each link, computed when not given).

    Returns (what the builder built, {link name: what it built for the link}, primary render
    materials); with ManiSkill's builders these are ManiSkill's wrappers.
    """
    folder = write_urdf(model, model.kind).parent if folder is None else folder
    material = sapien.physx.PhysxMaterial(friction, friction, 0.0)
    if not model.joint_names:
        builder = scene.create_actor_builder()
        link = model.links[0]
        primary = add_link_geometry(sapien, builder, link, folder, material, (inertias or {}).get(link.name))
        builder.set_name(name)
        builder.set_initial_pose(sapien.Pose([float(v) for v in initial_position]))
        actor = builder.build_kinematic(name=name) if model.fixed_base else builder.build(name=name)
        return actor, {"base": actor}, primary
    builder = scene.create_articulation_builder()
    builder.set_initial_pose(sapien.Pose([float(v) for v in initial_position]))
    link_builders, primary = {}, []
    for link in model.links:
        parent = link_builders[link.joint.parent] if link.joint else None
        link_builder = builder.create_link_builder(parent)
        link_builder.set_name(link.name)
        primary += add_link_geometry(
            sapien, link_builder, link, folder, material, (inertias or {}).get(link.name)
        )
        if link.joint is not None:
            # A revolute joint turns about its frame's x axis: align x with the model's axis.
            frame = _axis_frame(link.joint.axis)
            link_builder.set_joint_name(link.name)
            link_builder.set_joint_properties(
                "revolute",
                limits=[[link.joint.lower, link.joint.upper]],
                pose_in_parent=pose(sapien, link.joint.origin, frame),
                pose_in_child=pose(sapien, (0, 0, 0), frame),
                friction=0.0,
                damping=0.0,
            )
        link_builders[link.name] = link_builder
    articulation = _build_articulation(builder, name, model.fixed_base)
    for joint in articulation.get_active_joints():
        # The builder's joints read back a small default friction that holds a light lid open.
        joint.set_friction(0.0)
    links = {link.name: link for link in articulation.get_links()}
    return articulation, links, primary


def _build_articulation(builder, name: str, fixed: bool):
    if "name" in inspect.signature(builder.build).parameters:  # ManiSkill's builder names it here
        return builder.build(name=name, fix_root_link=fixed)
    articulation = builder.build(fix_root_link=fixed)
    articulation.name = name
    return articulation


def _axis_frame(axis) -> np.ndarray:
    """A rotation whose x axis is ``axis``."""
    x = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)

    return Rotation.from_matrix(np.column_stack([x, y, z])).as_quat()


def build_table(sapien, scene):
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=list(TABLE_HALF))
    builder.add_box_visual(
        half_size=list(TABLE_HALF),
        material=sapien.render.RenderMaterial(base_color=list(TABLE_RGBA), roughness=0.9),
    )
    builder.set_initial_pose(sapien.Pose(list(TABLE_CENTRE)))
    table = builder.build_static(name="table")
    floor = scene.create_actor_builder()
    floor.add_plane_collision(sapien.Pose([0, 0, FLOOR_Z], wxyz(quat_from_rpy((0, -math.pi / 2, 0)))))
    floor.add_box_visual(
        sapien.Pose([0, 0, FLOOR_Z - 0.01]),
        half_size=[4, 4, 0.01],
        material=sapien.render.RenderMaterial(base_color=list(FLOOR_RGBA)),
    )
    floor.set_initial_pose(sapien.Pose())
    return table, floor.build_static(name="floor")


def build_drop(sapien, scene, index: int, radius: float):
    builder = scene.create_actor_builder()
    builder.set_initial_pose(sapien.Pose(drop_parking(index)))
    builder.add_sphere_collision(radius=radius)
    builder.add_sphere_visual(
        radius=radius, material=sapien.render.RenderMaterial(base_color=list(DROP_RGBA))
    )
    builder.set_mass_and_inertia(DROP_MASS, sapien.Pose(), [0.4 * DROP_MASS * radius**2] * 3)
    return builder.build(name=f"drop_{index}")


def principal_point(size: int) -> tuple[float, float]:
    """Where the optical axis meets the image, in SAPIEN's pixel coordinates, so a point lands
    on the same pixel as in PyBullet's renderer (measured: cup masks then agree to IoU 1.0;
    SAPIEN's default centre is half a pixel off in x and in y)."""
    return size / 2 + 0.5, size / 2 - 0.5


def look_at(eye, target, up) -> np.ndarray:
    """Camera orientation (xyzw) for SAPIEN's convention: x forward, y left, z up."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    left = np.cross(np.asarray(up, float), forward)
    left /= np.linalg.norm(left)
    true_up = np.cross(forward, left)
    return Rotation.from_matrix(np.column_stack([forward, left, true_up])).as_quat()


def segmentation_lookup(ids: dict[int, int]) -> np.ndarray:
    """A table from SAPIEN's per-scene entity ids to the keyframe env's object numbers (task
    objects 1..n in task order, then the robot; 0 for anything else), and one past the largest
    id for what falls outside. Index it with ``np.clip(ids, 0, len(table) - 1)``."""
    table = np.zeros(max(ids, default=0) + 2, dtype=np.int32)
    for scene_id, number in ids.items():
        table[scene_id] = number
    return table
