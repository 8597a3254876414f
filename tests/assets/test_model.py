"""The backend-neutral object model: its links and joints, regions, and the centre ``inside``
tests."""

import numpy as np
import pytest
import trimesh

from pocr_bench.assets.model import AssetModel, Joint, Link, Region, Visual, centre_of

GREY = (0.5, 0.5, 0.5, 1.0)


def _box(extents, offset):
    return trimesh.creation.box(extents, trimesh.transformations.translation_matrix(offset))


def _model():
    base = Link("base", 0.3, [Visual(_box((0.2, 0.1, 0.1), (0.0, 0.0, 0.05)), GREY)])
    base.visuals.append(Visual(_box((0.1, 0.1, 0.1), (0.2, 0.0, 0.05)), GREY, primary=False))
    lid = Link("lid", 0.05, joint=Joint("base", (0.0, 0.05, 0.1), (1.0, 0.0, 0.0), 0.0, 2.6))
    return AssetModel(
        "box", [base, lid], 0.15, {"inside": Region("base", (-0.1, -0.05, 0.0), (0.1, 0.05, 0.1))}
    )


def test_links_and_joints_are_named_and_found():
    model = _model()
    assert model.link_names == ["base", "lid"] and model.joint_names == ["lid"]
    assert model.link("lid").joint.parent == "base"
    with pytest.raises(KeyError):
        model.link("door")


def test_the_centre_is_of_the_base_link_s_drawn_geometry():
    np.testing.assert_allclose(centre_of(_model()), (0.075, 0.0, 0.05), atol=1e-9)


def test_a_region_holds_points_inside_its_box_or_over_its_footprint():
    region = _model().regions["inside"]
    assert region.contains(np.array([0.0, 0.0, 0.05])) and region.contains(np.array([0.1, 0.05, 0.1]))
    assert not region.contains(np.array([0.0, 0.0, 0.2]))
    assert region.contains(np.array([0.0, 0.0, 0.2]), above=True)
    assert not region.contains(np.array([0.0, 0.2, 0.05]), above=True)
