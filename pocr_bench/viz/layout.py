"""Entity paths, slot colours and the layout of each recording kind (see the package docstring)."""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from pathlib import Path

import rerun.blueprint as rrb

from ..learn.replay import SWAPS

APPLICATION_ID = "pocr-bench"  # the prefix of every kind's application id
KINDS = ("collect", "segcheck", "rollout", "replay")

RGB = "camera/rgb"
GT_SEG = "camera/gt_seg"
PRED_SEG = "camera/pred_seg"
SLOTS = "slots"
COST = "binding/cost"
COST_MAP = "binding/cost_map"
ASSIGNMENT = "binding/assignment"
BINDING_ERRORS = "binding/errors"
PROPOSALS = "where/proposals"
SCREENED_OUT = "where/screened_out"
SUPPRESSED = "where/suppressed"
BACKGROUND = "where/background"
EE = "robot/ee"
EE_PATH = "robot/ee/path"
KEYFRAMES = "robot/keyframes"
ACTION = "policy/action"
EXPERT_ACTION = "policy/expert_action"
EVENTS = "events"
FIRST_ERROR = "attribution/first_error"
ERROR_COLOR = (255, 30, 30)
TRANSPARENT = (0, 0, 0, 0)
REPLAYS = "replays"  # a replay recording's log of where each replay parts from the original
ORIGINAL = "original"  # the tree of the rollout the replays branch from
# A replay recording's panels of each tree, tabbed below its camera.
REPLAY_TABS = ("ground truth", "predicted", "scene", "metrics", "events")
TILE_SIZE = 48  # pixels of a slot's tile: large enough to read in a panel, under 1 KB as a JPEG


def slot_mask(slot: int) -> str:
    return f"{SLOTS}/{slot}/mask"


def slot_bbox(slot: int) -> str:
    return f"{SLOTS}/{slot}/bbox"


def slot_input(slot: int) -> str:
    """The slot's encoder input (its masked frame) cropped to the slot; ``/outline`` below it is
    the mask's outline and ``/label`` the tile's frame with the slot's label."""
    return f"{SLOTS}/{slot}/input"


def object_entity(name: str) -> str:
    return f"objects/{name}"


def metric(name: str) -> str:
    return f"metrics/{name}"


def palette(index: int) -> tuple[int, int, int]:
    """Colour ``index`` (a slot, or an object id - 1), the same in every recording: hues spaced by
    the golden ratio stay apart for any number of colours."""
    red, green, blue = colorsys.hsv_to_rgb((0.07 + index * 0.618034) % 1.0, 0.8, 0.95)
    return int(255 * red), int(255 * green), int(255 * blue)


def application_id(kind: str, num_slots: int) -> str:
    """One application id per recording kind and slot count: the viewer applies a layout to the
    recordings of its application id, so recordings of every kind can be opened together, each in
    its own layout."""
    if kind not in KINDS:
        raise ValueError(f"unknown recording kind {kind!r}: one of {', '.join(KINDS)}")
    return f"{APPLICATION_ID}-{kind}" + (f"-{num_slots}-slots" if num_slots else "")


def blueprint_path(folder, kind: str, num_slots: int) -> Path:
    """The layout file beside a folder's recordings of one kind and slot count."""
    return Path(folder) / f"{application_id(kind, num_slots)}.rbl"


@dataclass(frozen=True)
class View:
    """One panel: a title, what it draws (``2d``, ``3d``, ``series``, ``text`` or ``tensor``), its
    origin and the entities it shows."""

    name: str
    space: str
    contents: tuple[str, ...]
    origin: str = "/"
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None  # x and y range shown


# Tabbed in one panel, beside the ground truth: the predicted slots, then what the segmenter
# proposed and what screening and NMS dropped.
SEGMENTATION_TABS = ("predicted", "proposals", "screened out", "suppressed", "background")


def replay_trees(num_slots: int) -> tuple[str, ...]:
    """The entity trees of a replay recording: the original rollout, then one per swap (a method
    without slots has the expert's keyframe only)."""
    return (ORIGINAL, *(SWAPS if num_slots else ("expert_keyframe",)))


def layout_slots(path) -> int:
    """The slot count a layout file (``blueprint_path``) was written for."""
    stem = Path(path).stem
    return int(stem.split("-")[-2]) if stem.endswith("-slots") else 0


def views(kind: str, num_slots: int) -> dict[str, View]:
    """Every panel of a kind's layout, by name: only what that kind logs. A replay recording has
    a rollout's camera and :data:`REPLAY_TABS` panels once per tree, named ``<tree>: <panel>``."""
    application_id(kind, num_slots)  # checks the kind
    if kind == "replay":
        return _replay_views(num_slots)
    found = [View("ground truth", "2d", (RGB, GT_SEG))]
    if num_slots:
        boxes = tuple(p for i in range(num_slots) for p in (slot_mask(i), slot_bbox(i)))
        found.insert(0, View("camera: slots", "2d", (RGB, *boxes, BINDING_ERRORS)))
        found.append(View("predicted", "2d", (RGB, PRED_SEG)))
        found += [
            View(path.split("/")[1].replace("_", " "), "2d", (RGB, path))
            for path in (PROPOSALS, SCREENED_OUT, SUPPRESSED, BACKGROUND)
        ]
        found.append(View("binding cost", "2d", (COST_MAP, ASSIGNMENT), origin="binding"))
        found.append(View("cost numbers", "tensor", (COST,), origin=COST))
        # A tile's label sits below its frame: the fixed bounds leave room for it.
        tile = ((-1.0, TILE_SIZE + 1.0), (-1.0, TILE_SIZE + 10.0))
        found += [
            View(f"slot {i}", "2d", (f"{slot_input(i)}/**",), origin=slot_input(i), bounds=tile)
            for i in range(num_slots)
        ]
    else:
        found.insert(0, View("camera", "2d", (RGB,)))
    if kind != "segcheck":
        found.append(View("scene", "3d", ("robot/**", "objects/**", "policy/**")))
    found.append(View("metrics", "series", ("metrics/**",), origin="metrics"))
    found.append(View("events", "text", (EVENTS, FIRST_ERROR) if kind == "rollout" else (EVENTS,)))
    return {view.name: view for view in found}


def _replay_views(num_slots: int) -> dict[str, View]:
    rollout = views("rollout", num_slots)
    camera = "camera: slots" if num_slots else "camera"
    found = {}
    for tree in replay_trees(num_slots):
        for name in (camera, *REPLAY_TABS):
            if name not in rollout:
                continue
            view = rollout[name]
            origin = f"/{tree}" if view.origin == "/" else f"/{tree}/{view.origin}"
            contents = tuple(f"{tree}/{path}" for path in view.contents)
            found[f"{tree}: {name}"] = View(f"{tree}: {name}", view.space, contents, origin, view.bounds)
    found[REPLAYS] = View(REPLAYS, "text", (REPLAYS,))
    return found


def _rerun_view(view: View):
    make = {
        "2d": rrb.Spatial2DView,
        "3d": rrb.Spatial3DView,
        "series": rrb.TimeSeriesView,
        "text": rrb.TextLogView,
        "tensor": rrb.TensorView,
    }[view.space]
    extra = {}
    if view.bounds is not None:
        extra["visual_bounds"] = rrb.VisualBounds2D(x_range=view.bounds[0], y_range=view.bounds[1])
    return make(name=view.name, origin=view.origin, contents=list(view.contents), **extra)


def default_blueprint(kind: str, num_slots: int):
    """The camera with slot overlays beside the binding cost, the ground truth and predicted
    segmentations in their own panels, one tile per slot; the scene, metrics and events at the
    side."""
    panels = {name: _rerun_view(view) for name, view in views(kind, num_slots).items()}
    if kind == "replay":
        return _replay_blueprint(panels, num_slots)
    side = [panels[name] for name in ("scene", "metrics", "events") if name in panels]
    if not num_slots:
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Horizontal(panels["camera"], panels["ground truth"]),
                rrb.Vertical(*side),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
    segmentations = rrb.Vertical(
        panels["ground truth"],
        rrb.Tabs(*(panels[name] for name in SEGMENTATION_TABS)),
    )
    rows = math.ceil(num_slots / 5)
    tiles = rrb.Grid(
        *(panels[f"slot {i}"] for i in range(num_slots)),
        grid_columns=math.ceil(num_slots / rows),
        name="slots",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(panels["camera: slots"], segmentations, column_shares=[3, 2]),
                tiles,
                row_shares=[3, 2] if rows == 1 else [1, 1],
            ),
            rrb.Vertical(rrb.Tabs(panels["binding cost"], panels["cost numbers"]), *side),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def _replay_blueprint(panels: dict, num_slots: int):
    """The trees side by side, each its camera above its tabbed panels, over the replays' log."""
    camera = "camera: slots" if num_slots else "camera"
    trees = [
        rrb.Vertical(
            panels[f"{tree}: {camera}"],
            rrb.Tabs(*(panels[f"{tree}: {name}"] for name in REPLAY_TABS if f"{tree}: {name}" in panels)),
            name=tree,
        )
        for tree in replay_trees(num_slots)
    ]
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*trees), panels[REPLAYS], row_shares=[5, 1]), collapse_panels=True
    )
