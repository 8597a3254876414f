"""Background screening: the elbow rule, the table and floor screened out of demo frames, and
the background cells resized to the frame."""

import cv2
import numpy as np
import pytest

from pocr_bench.demos.reader import read_demos
from pocr_bench.what.efficientnet import load_effnet
from pocr_bench.where.screening import BackgroundModel, elbow, fit_background


def test_elbow_rule():
    assert elbow([100, 40, 35, 34], [2, 3, 4, 5]) == 3
    assert elbow([100, 90, 80], [2, 3, 4], gain=0.05) == 4


def test_screening_removes_table_and_floor(demos):
    _, episodes = read_demos(demos)
    effnet = load_effnet()
    featurize = lambda images: effnet.dense_features(images, stride=8).numpy()  # noqa: E731
    images = np.stack([frame for d in episodes for frame in d.rgb[:3]])
    model = fit_background(images, featurize)
    assert model.foreground.any() and not model.foreground.all()
    segs = np.stack([s for d in episodes for s in d.seg[:3]])
    background = model.background_masks(featurize(images), images.shape[1:3])
    table = segs == 0
    objects = (segs != 0) & (segs != 3)  # the cups
    assert background[table].mean() > 0.85  # most of the table and floor is screened out
    assert background[objects].mean() < 0.3  # most cup pixels survive


@pytest.mark.parametrize(
    ("cells", "frame"), [((28, 28), (128, 128)), ((16, 16), (128, 128)), ((7, 9), (53, 37))]
)
def test_background_masks_are_the_background_cells_resized_to_the_frame(cells, frame):
    rng = np.random.default_rng(cells[1])
    centroids = rng.normal(size=(5, 6)).astype(np.float32)
    model = BackgroundModel(centroids, np.array([True, False, True, False, False]))
    features = rng.normal(size=(3, 6) + cells).astype(np.float32)
    masks = model.background_masks(features, frame)
    assert masks.shape == (3,) + frame and masks.dtype == bool
    for frame_features, mask in zip(features, masks):
        nearest = np.argmax(np.einsum("kc,chw->khw", centroids, frame_features), axis=0)
        background = (~model.foreground[nearest]).astype(np.float32)
        resized = cv2.resize(background, frame[::-1], interpolation=cv2.INTER_LINEAR)
        np.testing.assert_array_equal(mask, resized > 0.5)
