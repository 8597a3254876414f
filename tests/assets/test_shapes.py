"""The procedural objects look like what they are named."""

import numpy as np

from pocr_bench.assets import build_asset

GREY = (0.5, 0.5, 0.5, 1.0)


def test_graspable_objects_fit_the_gripper():
    # The Panda opens to 8 cm; every object grasped by an expert must be narrower.
    for kind in ("cup", "crumpled_paper", "wine_bottle", "phone_handset"):
        mesh = build_asset(kind, GREY, {}).links[0].visuals[0].mesh
        extent = mesh.bounds[1] - mesh.bounds[0]
        assert min(extent[:2]) < 0.075, kind


def test_cup_has_an_opening():
    mesh = build_asset("cup", GREY, {}).links[0].visuals[0].mesh
    height = mesh.bounds[1][2]
    # vertices near the axis lie only at the bottom: the inside is hollow up to the rim
    near_axis = mesh.vertices[np.linalg.norm(mesh.vertices[:, :2], axis=1) < 0.02]
    assert near_axis[:, 2].max() < 0.2 * height


def test_carrot_is_orange_and_tapered():
    model = build_asset("carrot", (0.95, 0.45, 0.05, 1.0), {})
    root = model.links[0].visuals[0]
    r, g, b, _ = root.color
    assert r > 0.8 and 0.3 < g < 0.6 and b < 0.2
    v = root.mesh.vertices
    one_end = np.ptp(v[v[:, 0] < v[:, 0].min() + 0.02][:, 2])
    other_end = np.ptp(v[v[:, 0] > v[:, 0].max() - 0.02][:, 2])
    assert max(one_end, other_end) > 3 * min(one_end, other_end)


def test_banana_is_yellow_and_curved():
    model = build_asset("banana", (0.96, 0.85, 0.2, 1.0), {})
    peel = model.links[0].visuals[0]
    assert peel.color[0] > 0.8 and peel.color[1] > 0.7 and peel.color[2] < 0.4
    v = peel.mesh.vertices
    ends = v[np.argsort(v[:, 0])[[0, -1]]]
    middle = v[np.abs(v[:, 0]) < 0.01]
    # the middle of the banana is well off the straight line between its ends
    assert abs(middle[:, 1].mean() - ends[:, 1].mean()) > 0.02
