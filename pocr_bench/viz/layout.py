"""Entity paths, slot colours and the default blueprint (see the package docstring)."""

from __future__ import annotations

import colorsys

APPLICATION_ID = "pocr-bench"

RGB = "camera/rgb"
GT_SEG = "camera/gt_seg"
PRED_SEG = "camera/pred_seg"
SLOTS = "slots"
COST = "binding/cost"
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


def slot_mask(slot: int) -> str:
    return f"{SLOTS}/{slot}/mask"


def slot_bbox(slot: int) -> str:
    return f"{SLOTS}/{slot}/bbox"


def object_entity(name: str) -> str:
    return f"objects/{name}"


def metric(name: str) -> str:
    return f"metrics/{name}"


def palette(index: int) -> tuple[int, int, int]:
    """Colour ``index`` (a slot, or an object id - 1), the same in every recording: hues spaced by
    the golden ratio stay apart for any number of colours."""
    red, green, blue = colorsys.hsv_to_rgb((0.07 + index * 0.618034) % 1.0, 0.8, 0.95)
    return int(255 * red), int(255 * green), int(255 * blue)


def blueprint_path(folder, num_slots: int):
    """The layout file beside a folder's recordings (one per slot count)."""
    from pathlib import Path

    return Path(folder) / f"pocr-bench-{num_slots}-slots.rbl"


def default_blueprint(num_slots: int):
    """Image with overlays and ground truth; a grid of slot views; the 3D scene, time series,
    cost matrix and events."""
    import rerun.blueprint as rrb

    overlay = rrb.Spatial2DView(
        name="camera: slots",
        origin="/",
        contents=[RGB, PRED_SEG, BINDING_ERRORS] + [slot_bbox(i) for i in range(num_slots)],
    )
    truth = rrb.Spatial2DView(name="ground truth", origin="/", contents=[RGB, GT_SEG, BINDING_ERRORS])
    where = [
        rrb.Spatial2DView(name=path.split("/")[1].replace("_", " "), origin="/", contents=[RGB, path])
        for path in (PROPOSALS, SCREENED_OUT, SUPPRESSED, BACKGROUND)
    ]
    slots = rrb.Grid(
        *[
            rrb.Spatial2DView(name=f"slot {i}", origin="/", contents=[RGB, f"{SLOTS}/{i}/**"])
            for i in range(num_slots)
        ],
        grid_columns=5,
        name="slots",
    )
    scene = rrb.Spatial3DView(name="scene", origin="/", contents=["robot/**", "objects/**", "policy/**"])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Horizontal(overlay, rrb.Tabs(truth, *where)), slots, row_shares=[3, 2]),
            rrb.Vertical(
                scene,
                rrb.TimeSeriesView(name="metrics", origin="metrics"),
                rrb.Tabs(
                    rrb.TextLogView(name="events", origin="/", contents=[EVENTS, FIRST_ERROR]),
                    rrb.TensorView(name="binding cost", origin=COST),
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
