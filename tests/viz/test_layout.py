"""The viewer's layouts: each kind of recording has one that shows what it logs and nothing else."""

import json

import cv2
import numpy as np

from pocr_bench.bench.segcheck import run_segcheck
from pocr_bench.demos.reader import read_demos
from pocr_bench.viz import layout  # noqa: E402
from pocr_bench.viz.recorders import SegcheckRecorder  # noqa: E402

from ..planted import replay_rollout
from .recordings import read_entities, timed  # noqa: E402


def _shown_by(pattern: str, entity: str) -> bool:
    if pattern.endswith("/**"):
        return entity == pattern[:-3] or entity.startswith(pattern[:-2])
    return entity == pattern


def test_each_kind_has_a_layout_that_shows_what_it_logs_and_nothing_else(collected, tmp_path):
    """Every panel of a kind's layout shows something its recordings log, and everything they log
    is in some panel. The segmenter's slots also label each tile and mark the chosen cost cells."""
    data = collected / "demos" / "pick_up_cup.h5"
    attrs, _ = read_demos(data, 1)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    with SegcheckRecorder(tmp_path / "segcheck", "pick_up_cup", "felzenszwalb", objects) as checker:
        run_segcheck(data, "felzenszwalb", recorder=checker)
    rollout, _ = replay_rollout(data, "felzenszwalb", tmp_path / "rollout" / "pick_up_cup-seed0.rrd")
    recordings = {
        "collect": sorted((collected / "rerun").glob("*.rrd"))[0],
        "segcheck": checker.written[0],
        "rollout": rollout,
    }
    for kind, path in recordings.items():
        (layout_file,) = path.parent.glob("*.rbl")
        num_slots = layout.layout_slots(layout_file)
        assert layout_file.name == layout.blueprint_path(path.parent, kind, num_slots).name
        entities = read_entities(path)
        logged = {e for e, rows in entities.items() if any(row.get("step") is not None for row in rows)}
        views = layout.views(kind, num_slots)
        for name, view in views.items():
            assert any(_shown_by(p, e) for p in view.contents for e in logged), (kind, name)
        hidden = {e for e in logged if not any(_shown_by(p, e) for v in views.values() for p in v.contents)}
        assert not hidden, (kind, hidden)
        assert ("scene" in views) == (kind != "segcheck") and ("slot 0" in views) == bool(num_slots)
    # The tiles are the slots' encoder inputs, cropped: black outside the mask, the object inside.
    entities = read_entities(recordings["segcheck"])
    for blob in timed(entities["slots/0/input"], "EncodedImage:blob").values():
        tile = cv2.imdecode(np.frombuffer(bytes(blob[0]), np.uint8), cv2.IMREAD_COLOR)
        assert tile.shape == (layout.TILE_SIZE, layout.TILE_SIZE, 3)
        assert (tile.max(-1) < 16).mean() > 0.2 and tile.max() > 60
    # One box per bound slot on its chosen cost cell, labelled with the cost the matrix holds.
    costs = timed(entities["binding/cost"], "Tensor:data")
    for step, labels in timed(entities["binding/assignment"], "Boxes2D:labels").items():
        tensor = costs[step][0]
        values = np.array(tensor["buffer"], np.float32).reshape(tensor["shape"])
        assert len(labels) == int(np.isfinite(values).any(1).sum())
        assert {float(x) for x in labels} <= {round(float(v), 2) + 0.0 for v in values[np.isfinite(values)]}
