"""Procedural geometry for every task object.

Each generator takes keyword parameters (all with defaults, overridable from a task file's
``params`` table) plus the object's colour, and returns an :class:`AssetModel`. Every object's
frame sits at the centre of its footprint on the table, z up, so spawning is "place at (x, y)".
Sizes are chosen for the Panda gripper (at most 8 cm between the fingers).
"""

from __future__ import annotations

import inspect
import math
from typing import Callable

import numpy as np
import trimesh
from trimesh.creation import box as tm_box
from trimesh.creation import cylinder as tm_cylinder
from trimesh.creation import icosphere, revolve

from .model import RGBA, AssetModel, Collision, Joint, Link, Region, Visual

GENERATORS: dict[str, Callable[..., AssetModel]] = {}


def generator(kind: str):
    def register(fn):
        GENERATORS[kind] = fn
        return fn

    return register


def parameters_of(kind: str) -> dict[str, object]:
    """The tunable parameters of an asset kind with their defaults (colour excluded)."""
    signature = inspect.signature(GENERATORS[kind])
    return {name: p.default for name, p in signature.parameters.items() if name != "color"}


def build_asset(kind: str, color: RGBA, params: dict) -> AssetModel:
    return GENERATORS[kind](color=color, **params)


# ----------------------------------------------------------------------------- helpers


def _placed(mesh: trimesh.Trimesh, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh = mesh.copy()
    transform = trimesh.transformations.euler_matrix(*rpy, axes="sxyz")
    transform[:3, 3] = xyz
    mesh.apply_transform(transform)
    return mesh


def _box_part(size, xyz, rpy=(0.0, 0.0, 0.0)) -> tuple[trimesh.Trimesh, Collision]:
    """A box both drawn and collided with."""
    return _placed(tm_box(extents=size), xyz, rpy), Collision("box", tuple(size), tuple(xyz), tuple(rpy))


def _merge(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.util.concatenate(meshes)


def _ring_collisions(radius: float, wall: float, z_low: float, z_high: float, segments: int = 12):
    """A cylindrical wall approximated by boxes: concave shapes need compound collisions."""
    width = 2 * math.pi * radius / segments * 1.15
    boxes = []
    for i in range(segments):
        angle = 2 * math.pi * i / segments
        centre = (radius * math.cos(angle), radius * math.sin(angle), (z_low + z_high) / 2)
        boxes.append(Collision("box", (wall, width, z_high - z_low), centre, (0.0, 0.0, angle)))
    return boxes


def _open_box(size, wall: float) -> tuple[list[trimesh.Trimesh], list[Collision]]:
    """A box open at the top: floor and four walls, frame at the centre of the floor's underside."""
    sx, sy, sz = size
    parts = [
        _box_part((sx, sy, wall), (0, 0, wall / 2)),
        _box_part((wall, sy, sz), (sx / 2 - wall / 2, 0, sz / 2)),
        _box_part((wall, sy, sz), (-sx / 2 + wall / 2, 0, sz / 2)),
        _box_part((sx - 2 * wall, wall, sz), (0, sy / 2 - wall / 2, sz / 2)),
        _box_part((sx - 2 * wall, wall, sz), (0, -sy / 2 + wall / 2, sz / 2)),
    ]
    return [m for m, _ in parts], [c for _, c in parts]


def _interior(size, wall: float, above: float = 0.0) -> tuple[tuple, tuple]:
    sx, sy, sz = size
    return (-sx / 2 + wall, -sy / 2 + wall, wall), (sx / 2 - wall, sy / 2 - wall, sz + above)


# ----------------------------------------------------------------------------- objects


@generator("cup")
def cup(color: RGBA, radius: float = 0.032, height: float = 0.09, wall: float = 0.004, mass: float = 0.08):
    """An open cylindrical cup (a revolved wall profile, so it has a real opening)."""
    profile = [
        (0.0, 0.0),
        (radius, 0.0),
        (radius, height),
        (radius - wall, height),
        (radius - wall, wall),
        (0.0, wall),
    ]
    mesh = revolve(np.array(profile), sections=32)
    collisions = [Collision("cylinder", (radius, wall), (0, 0, wall / 2))]
    collisions += _ring_collisions(radius - wall / 2, wall, wall, height)
    link = Link("base", mass, [Visual(mesh, color)], collisions)
    return AssetModel("cup", [link], footprint_radius=radius)


@generator("crumpled_paper")
def crumpled_paper(color: RGBA, radius: float = 0.022, crumple: float = 0.18, mass: float = 0.02):
    """A ball of paper: an icosphere with fixed-seed radial noise, collided as its convex hull."""
    mesh = icosphere(subdivisions=2, radius=1.0)
    noise = np.random.default_rng(7).uniform(1.0 - crumple, 1.0, size=len(mesh.vertices))
    mesh.vertices = mesh.vertices * (radius * noise)[:, None]
    mesh.vertices[:, 2] -= mesh.vertices[:, 2].min()
    return AssetModel(
        "crumpled_paper",
        [Link("base", mass, [Visual(mesh, color)], [Collision("mesh", mesh=mesh)])],
        footprint_radius=radius,
    )


@generator("tomato")
def tomato(color: RGBA, radius: float = 0.024, squash: float = 0.82, mass: float = 0.05):
    """A slightly flattened red sphere with a green stem."""
    body = icosphere(subdivisions=3, radius=radius)
    body.vertices[:, 2] *= squash
    body.vertices[:, 2] -= body.vertices[:, 2].min()
    top = body.vertices[:, 2].max()
    stem = _placed(tm_cylinder(radius=0.004, height=0.012, sections=8), (0, 0, top + 0.004))
    visuals = [Visual(body, color), Visual(stem, (0.2, 0.55, 0.15, 1.0), primary=False)]
    return AssetModel(
        "tomato", [Link("base", mass, visuals, [Collision("mesh", mesh=body)])], footprint_radius=radius
    )


@generator("bin")
def rubbish_bin(color: RGBA, size: tuple = (0.24, 0.2, 0.1), wall: float = 0.008):
    """An open-topped bin; its interior is the region ``interior``."""
    meshes, collisions = _open_box(size, wall)
    low, high = _interior(size, wall)
    return AssetModel(
        "bin",
        [Link("base", 0.0, [Visual(_merge(meshes), color)], collisions)],
        footprint_radius=math.hypot(size[0], size[1]) / 2,
        regions={"interior": Region("base", low, high)},
        fixed_base=True,
    )


@generator("wine_bottle")
def wine_bottle(
    color: RGBA,
    radius: float = 0.028,
    body_height: float = 0.11,
    neck_radius: float = 0.013,
    shoulder_height: float = 0.035,
    neck_height: float = 0.05,
    mass: float = 0.15,
):
    """A bottle revolved from its profile; collided as body cylinder, shoulder hull and neck cylinder."""
    z_shoulder = body_height + shoulder_height
    z_top = z_shoulder + neck_height
    profile = [
        (0.0, 0.0),
        (radius, 0.0),
        (radius, body_height),
        (neck_radius, z_shoulder),
        (neck_radius, z_top),
        (0.0, z_top),
    ]
    glass = revolve(np.array(profile), sections=28)
    label = _placed(tm_cylinder(radius=radius + 0.0008, height=0.04, sections=28), (0, 0, body_height * 0.5))
    cap = _placed(tm_cylinder(radius=neck_radius + 0.001, height=0.012, sections=16), (0, 0, z_top - 0.006))
    shoulder = revolve(
        np.array([(0.0, body_height), (radius, body_height), (neck_radius, z_shoulder), (0.0, z_shoulder)]),
        sections=16,
    )
    collisions = [
        Collision("cylinder", (radius, body_height), (0, 0, body_height / 2)),
        Collision("mesh", mesh=shoulder),
        Collision("cylinder", (neck_radius, neck_height), (0, 0, z_shoulder + neck_height / 2)),
    ]
    visuals = [
        Visual(glass, color),
        Visual(label, (0.93, 0.88, 0.75, 1.0), primary=False),
        Visual(cap, (0.5, 0.05, 0.1, 1.0), primary=False),
    ]
    return AssetModel(
        "wine_bottle",
        [Link("base", mass, visuals, collisions)],
        footprint_radius=radius,
        points={"neck": ("base", (0, 0, z_shoulder + neck_height / 2))},
    )


@generator("wine_rack")
def wine_rack(
    color: RGBA,
    slot_width: float = 0.085,
    slot_height: float = 0.06,
    wall: float = 0.014,
    plate: float = 0.018,
):
    """A wooden rack: a base plate carrying a square holder whose opening is the region ``slot``."""
    outer = slot_width + 2 * wall
    plate_size = (outer + 0.05, outer + 0.02, plate)
    parts = [_box_part(plate_size, (0, 0, plate / 2))]
    z = plate + slot_height / 2
    parts += [
        _box_part((wall, outer, slot_height), (outer / 2 - wall / 2, 0, z)),
        _box_part((wall, outer, slot_height), (-outer / 2 + wall / 2, 0, z)),
        _box_part((slot_width, wall, slot_height), (0, outer / 2 - wall / 2, z)),
        _box_part((slot_width, wall, slot_height), (0, -outer / 2 + wall / 2, z)),
    ]
    half = slot_width / 2
    return AssetModel(
        "wine_rack",
        [Link("base", 0.0, [Visual(_merge([m for m, _ in parts]), color)], [c for _, c in parts])],
        footprint_radius=math.hypot(*plate_size[:2]) / 2,
        regions={"slot": Region("base", (-half, -half, plate - 0.005), (half, half, plate + 0.12))},
        fixed_base=True,
    )


@generator("phone_handset")
def phone_handset(
    color: RGBA, length: float = 0.17, width: float = 0.048, thickness: float = 0.03, mass: float = 0.1
):
    """A telephone handset: a grip bar with an earpiece and a mouthpiece at its ends."""
    end = 0.045
    parts = [
        _box_part((length - 2 * end, width * 0.8, thickness * 0.8), (0, 0, thickness * 0.6)),
        _box_part((end, width, thickness), (length / 2 - end / 2, 0, thickness / 2)),
        _box_part((end, width, thickness), (-length / 2 + end / 2, 0, thickness / 2)),
    ]
    return AssetModel(
        "phone_handset",
        [Link("base", mass, [Visual(_merge([m for m, _ in parts]), color)], [c for _, c in parts])],
        footprint_radius=length / 2,
    )


@generator("phone_base")
def phone_base(
    color: RGBA, length: float = 0.21, width: float = 0.12, height: float = 0.03, rim: float = 0.012
):
    """A phone base with a shallow cradle; the space above the cradle is the region ``cradle``."""
    parts = [
        _box_part((length, width, height), (0, 0, height / 2)),
        _box_part((rim, width, rim), (length / 2 - rim / 2, 0, height + rim / 2)),
        _box_part((rim, width, rim), (-length / 2 + rim / 2, 0, height + rim / 2)),
    ]
    keypad = _placed(tm_box(extents=(0.05, 0.04, 0.002)), (0, -width / 2 + 0.028, height + 0.001))
    visuals = [
        Visual(_merge([m for m, _ in parts]), color),
        Visual(keypad, (0.8, 0.8, 0.8, 1.0), primary=False),
    ]
    return AssetModel(
        "phone_base",
        [Link("base", 0.0, visuals, [c for _, c in parts])],
        footprint_radius=math.hypot(length, width) / 2,
        regions={
            "cradle": Region(
                "base", (-length / 2, -width / 2, height - 0.005), (length / 2, width / 2, height + 0.05)
            )
        },
        fixed_base=True,
    )


@generator("watering_can")
def watering_can(
    color: RGBA, radius: float = 0.042, height: float = 0.085, spout_length: float = 0.1, mass: float = 0.12
):
    """A can with a carrying bar on top (grasped across it) and a spout leaning out along +x.

    The spout's tip is the point ``spout_tip``; water is poured from there.
    """
    body = tm_cylinder(radius=radius, height=height, sections=28)
    body.apply_translation((0, 0, height / 2))
    bar_z = height + 0.035
    post = 0.012
    parts = [
        _box_part((post, post, bar_z - height), (0, 0.03, (height + bar_z) / 2)),
        _box_part((post, post, bar_z - height), (0, -0.03, (height + bar_z) / 2)),
        _box_part((0.016, 0.072, 0.016), (0, 0, bar_z)),
    ]
    tilt = math.radians(50)
    spout_base = np.array([radius * 0.8, 0.0, height * 0.3])
    direction = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    centre = spout_base + direction * spout_length / 2
    tip = spout_base + direction * spout_length
    spout = _placed(tm_cylinder(radius=0.008, height=spout_length, sections=12), centre, (0, tilt, 0))
    rose = _placed(tm_cylinder(radius=0.013, height=0.01, sections=12), tip, (0, tilt, 0))
    collisions = [Collision("cylinder", (radius, height), (0, 0, height / 2))] + [c for _, c in parts]
    collisions.append(Collision("cylinder", (0.008, spout_length), tuple(centre), (0, tilt, 0)))
    visuals = [
        Visual(_merge([body, spout, rose]), color),
        Visual(_merge([m for m, _ in parts]), (0.25, 0.25, 0.28, 1.0), primary=False),
    ]
    return AssetModel(
        "watering_can",
        [Link("base", mass, visuals, collisions)],
        footprint_radius=radius + 0.06,
        points={
            "spout_tip": ("base", tuple(tip)),
            "spout_base": ("base", tuple(spout_base)),
            "handle": ("base", (0.0, 0.0, bar_z)),
        },
    )


@generator("potted_plant")
def potted_plant(color: RGBA, radius: float = 0.06, height: float = 0.085, wall: float = 0.007):
    """A terracotta pot with soil and a leafy plant; the pot's inside is the region ``pot``.

    The foliage is drawn but not collided with, so poured water reaches the soil.
    """
    profile = [
        (0.0, 0.0),
        (radius * 0.8, 0.0),
        (radius, height),
        (radius - wall, height),
        (radius * 0.8 - wall, wall),
        (0.0, wall),
    ]
    pot = revolve(np.array(profile), sections=32)
    soil = _placed(tm_cylinder(radius=radius * 0.85, height=0.006, sections=24), (0, 0, height * 0.7))
    stem = _placed(tm_cylinder(radius=0.005, height=0.09, sections=8), (0.015, 0.0, height * 0.7 + 0.045))
    leaves = [
        _placed(icosphere(subdivisions=1, radius=0.022), (0.015 + dx, dy, height * 0.7 + dz))
        for dx, dy, dz in [(0, 0, 0.1), (0.02, 0.015, 0.08), (-0.018, -0.01, 0.085), (0.0, -0.02, 0.07)]
    ]
    visuals = [
        Visual(pot, color),
        Visual(soil, (0.3, 0.2, 0.12, 1.0), primary=False),
        Visual(_merge([stem] + leaves), (0.15, 0.5, 0.15, 1.0), primary=False),
    ]
    collisions = [Collision("cylinder", (radius * 0.8, wall), (0, 0, wall / 2))]
    collisions += _ring_collisions(radius * 0.9 - wall / 2, wall, wall, height, segments=14)
    # The interior up to 3 mm short of the ring's inner face: a drop (6 mm) that rolled against
    # the wall is in (it was outside the old, 6 mm tighter square), and the square's corners stay
    # nearer the centre than any drop outside the pot can be.
    inner = radius * 0.9 - wall - 0.003
    return AssetModel(
        "potted_plant",
        [Link("base", 0.0, visuals, collisions)],
        footprint_radius=radius,
        regions={
            "pot": Region("base", (-inner, -inner, 0.0), (inner, inner, height)),
            # RLBench's water_plants releases its drops when the spout reaches a point over the
            # pot: here, anywhere over the pot's middle.
            "pour_point": Region(
                "base", (-inner / 2, -inner / 2, height), (inner / 2, inner / 2, height + 0.3)
            ),
        },
        fixed_base=True,
    )


def _hinged(
    kind: str,
    base_visuals,
    base_collisions,
    lid_size,
    hinge_z: float,
    lid_color: RGBA,
    lid_extra=(),
    footprint=0.1,
    max_open=1.95,
):
    """A base with a lid hinged along y at its far (+x) edge; joint ``lid`` is 0 when shut."""
    lx, ly, lt = lid_size
    lid_mesh = tm_box(extents=lid_size)
    lid_mesh.apply_translation((-lx / 2, 0, lt / 2))
    lid = Link(
        "lid",
        0.05,
        [Visual(lid_mesh, lid_color)] + list(lid_extra),
        [Collision("box", tuple(lid_size), (-lx / 2, 0, lt / 2))],
        joint=Joint("base", (lx / 2, 0.0, hinge_z), (0.0, 1.0, 0.0), 0.0, max_open),
    )
    base = Link("base", 0.0, base_visuals, base_collisions)
    return AssetModel(kind, [base, lid], footprint_radius=footprint, fixed_base=True)


@generator("hinged_box")
def hinged_box(
    color: RGBA,
    size: tuple = (0.16, 0.12, 0.08),
    wall: float = 0.006,
    max_open_deg: float = math.degrees(1.95),
):
    """An open box with a hinged lid that opens to ``max_open_deg`` (its stop)."""
    meshes, collisions = _open_box(size, wall)
    darker = tuple(c * 0.8 for c in color[:3]) + (1.0,)
    return _hinged(
        "hinged_box",
        [Visual(_merge(meshes), color)],
        collisions,
        (size[0], size[1], 0.008),
        size[2],
        darker,
        footprint=math.hypot(size[0], size[1]) / 2 + 0.04,
        max_open=math.radians(max_open_deg),
    )


@generator("laptop")
def laptop(color: RGBA, size: tuple = (0.16, 0.24, 0.014), max_open_deg: float = 120.0):
    """A laptop: a keyboard base and a screen hinged at the back edge."""
    sx, sy, sz = size
    base_mesh, base_collision = _box_part(size, (0, 0, sz / 2))
    keyboard = _placed(tm_box(extents=(sx * 0.45, sy * 0.85, 0.002)), (sx * 0.12, 0, sz + 0.001))
    touchpad = _placed(tm_box(extents=(sx * 0.18, sy * 0.3, 0.002)), (-sx * 0.3, 0, sz + 0.001))
    display = _placed(tm_box(extents=(sx * 0.85, sy * 0.9, 0.002)), (-sx / 2, 0, 0.0))
    base_visuals = [
        Visual(base_mesh, color),
        Visual(_merge([keyboard, touchpad]), (0.12, 0.12, 0.14, 1.0), primary=False),
    ]
    screen = Visual(display, (0.1, 0.15, 0.3, 1.0), primary=False)
    return _hinged(
        "laptop",
        base_visuals,
        [base_collision],
        (sx, sy, 0.008),
        sz,
        color,
        lid_extra=(screen,),
        footprint=math.hypot(sx, sy) / 2 + 0.03,
        max_open=math.radians(max_open_deg),
    )


@generator("carrot")
def carrot(color: RGBA, length: float = 0.15, radius: float = 0.017, mass: float = 0.06):
    """An orange tapered root lying on its side, with green leaves at its thick end."""
    profile = [(0.0, 0.0), (radius * 0.35, 0.0)] + [
        (radius * (1 - t) ** 0.8 + 1e-4, length * t) for t in np.linspace(0.05, 1.0, 12)
    ]
    profile = [(r, z) for r, z in profile[:-1]] + [(0.0, length)]
    root = revolve(np.array(profile), sections=20)
    # Thick end at the origin, tip along +x, lying on the table.
    root = _placed(root, (-length / 2, 0, radius), (0, math.pi / 2, 0))
    root.vertices[:, 0] = -root.vertices[:, 0]
    root.invert()
    leaves = [
        _placed(
            tm_cylinder(radius=0.003, height=0.06, sections=6),
            (length / 2 + 0.025, dy, radius + dz),
            (0, math.pi / 2 + tilt, 0),
        )
        for dy, dz, tilt in [(0.0, 0.004, 0.15), (0.008, 0.0, -0.1), (-0.008, 0.002, 0.3)]
    ]
    visuals = [Visual(root, color), Visual(_merge(leaves), (0.2, 0.6, 0.15, 1.0), primary=False)]
    return AssetModel(
        "carrot",
        [Link("base", mass, visuals, [Collision("mesh", mesh=root)])],
        footprint_radius=length / 2 + 0.05,
    )


@generator("banana")
def banana(
    color: RGBA,
    arc_radius: float = 0.11,
    arc_degrees: float = 110.0,
    radius: float = 0.017,
    mass: float = 0.1,
):
    """A yellow curved banana lying on the table, drawn as a tube swept along an arc with tapered brown tips."""
    rings, ring_points = 24, 14
    angles = np.linspace(-math.radians(arc_degrees) / 2, math.radians(arc_degrees) / 2, rings)
    vertices = []
    for i, a in enumerate(angles):
        t = i / (rings - 1)
        r = radius * max(0.25, math.sin(math.pi * t) ** 0.5)
        centre = np.array(
            [
                arc_radius * math.sin(a),
                arc_radius * (1 - math.cos(a)) - arc_radius * (1 - math.cos(angles[0])) / 2,
                radius,
            ]
        )
        normal = np.array([-math.sin(a), math.cos(a), 0.0])
        for k in range(ring_points):
            phi = 2 * math.pi * k / ring_points
            # Banana cross-sections are slightly angular: flatten the circle a little.
            vertices.append(
                centre + r * (math.cos(phi) * normal + 0.9 * math.sin(phi) * np.array([0, 0, 1.0]))
            )
    vertices = np.array(vertices)
    faces = []
    for i in range(rings - 1):
        for k in range(ring_points):
            a, b = i * ring_points + k, i * ring_points + (k + 1) % ring_points
            c, d = a + ring_points, b + ring_points
            faces += [(a, c, b), (b, c, d)]
    start, end = len(vertices), len(vertices) + 1
    vertices = np.vstack([vertices, vertices[:ring_points].mean(0), vertices[-ring_points:].mean(0)])
    for k in range(ring_points):
        faces.append((start, k, (k + 1) % ring_points))
        last = (rings - 1) * ring_points
        faces.append((end, last + (k + 1) % ring_points, last + k))
    vertices[:, 2] -= vertices[:, 2].min()
    peel = trimesh.Trimesh(vertices=vertices, faces=np.array(faces), process=True)
    trimesh.repair.fix_normals(peel)
    tips = [_placed(icosphere(subdivisions=1, radius=radius * 0.3), vertices[i]) for i in (start, end)]
    # A curved body is concave: collide with the convex hulls of three pieces along the arc.
    pieces = np.array_split(np.arange(rings), 3)
    collisions = [
        Collision(
            "mesh",
            mesh=trimesh.Trimesh(
                vertices=vertices[
                    np.concatenate([np.arange(i * ring_points, (i + 1) * ring_points) for i in idx])
                ]
            ).convex_hull,
        )
        for idx in pieces
    ]
    visuals = [Visual(peel, color), Visual(_merge(tips), (0.35, 0.25, 0.1, 1.0), primary=False)]
    return AssetModel("banana", [Link("base", mass, visuals, collisions)], footprint_radius=arc_radius * 0.9)
