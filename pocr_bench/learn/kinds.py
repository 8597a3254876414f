"""The kinds of representation a method has, each as one object that knows how its stored frames
are encoded for training, how it observes a running episode, and which policy inputs its arrays
become: the ``state`` ceiling, object ``slots``, a ``flat`` frozen image embedding, and
``scratch`` (the frame itself, for a CNN trained with the policy).

A method names its kind by its ``representation`` (with ``what = "scratch"`` for the last);
:func:`kind_of` is the one place that reads those names. A new representation is a new class
here, not a search for every place that branches on a name.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..what import build_encoder
from .inputs import randomised_headings, slot_vectors, state_features
from .observers import FlatObserver, FrameObserver, SlotObserver, StateObserver

if TYPE_CHECKING:
    from ..config import RunConfig
    from .method import Method  # which names its kind through kind_of


class RepresentationKind:
    name: str
    has_slots = False  # object slots: masks, binding, their attribution and their swaps
    uses_encoder = True  # a frozen "what" (or a "what" trained with the policy) embeds its frames
    reads_frames = True  # its rollouts observe camera frames

    def encode_demos(
        self, method: Method, config: RunConfig, task: str, data: Path, demos, cache: Path, weights_dir
    ):
        """Per-frame arrays of every frame of the demo file ``data`` (``demos``: the file, already
        read), cached where encoding costs, and the kind's observer
        (:mod:`pocr_bench.learn.observers`) that makes the same arrays online."""
        raise NotImplementedError

    def policy_arrays(self, arrays: dict, rgb: np.ndarray) -> dict:
        """The policy's inputs besides proprioception, from this kind's arrays."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<representation {self.name}>"


class State(RepresentationKind):
    """The ceiling: the task's object poses, read from the simulator."""

    name = "state"
    uses_encoder = False
    reads_frames = False

    def encode_demos(self, method, config, task, data, demos, cache, weights_dir):
        # start-up: the presets name methods' kinds; task files, demos and torch load only to encode
        from ..task.spec import load_task  # noqa: PLC0415

        spec = load_task(task)
        poses = np.concatenate([d.object_poses for d in demos.demos])
        observer = StateObserver(method, spec, config.policy.proprio)
        return {"features": state_features(poses, randomised_headings(spec))}, observer

    def policy_arrays(self, arrays, rgb):
        return {"features": arrays["features"]}


class Slots(RepresentationKind):
    """Object slots from the where + what pipeline, bound online from each episode's last frame."""

    name = "slots"
    has_slots = True

    def encode_demos(self, method, config, task, data, demos, cache, weights_dir):
        from .representations import SlotConfig, SlotDataset  # noqa: PLC0415 (start-up: as in State)

        where = replace(config.where, segmenter=method.where, screening=method.screening)
        slot_config = SlotConfig(
            where, method.what, method.location, config.what.numerics(), config.compute.device
        )
        dataset = SlotDataset(data, slot_config, cache, weights_dir, demos)
        return dataset.load(), SlotObserver(method, dataset.representation, config.policy.proprio)

    def policy_arrays(self, arrays, rgb):
        found = {"slots": slot_vectors(arrays["embeddings"], arrays["locations"], arrays["valid"])}
        if "masks" in arrays:  # a "what" trained with the policy sees each slot's pixels
            found["rgb"], found["masks"] = rgb, arrays["masks"]
        if "crops" in arrays:
            found["crops"] = arrays["crops"]
        return found


class Flat(RepresentationKind):
    """A frozen encoder's embedding of the whole frame."""

    name = "flat"

    def encode_demos(self, method, config, task, data, demos, cache, weights_dir):
        from .representations import FlatDataset  # noqa: PLC0415 (start-up: as in State)

        numerics, device = config.what.numerics(), config.compute.device
        encoder = build_encoder(method.what, weights_dir, device, numerics)
        flat = FlatDataset(data, method.what, cache, weights_dir, numerics, device)
        return flat.load(), FlatObserver(method, encoder, config.policy.proprio)

    def policy_arrays(self, arrays, rgb):
        return {"features": arrays["features"]}


class Scratch(RepresentationKind):
    """The frame itself: the policy trains its own CNN on it."""

    name = "scratch"

    def encode_demos(self, method, config, task, data, demos, cache, weights_dir):
        return {}, FrameObserver(method, config.policy.proprio)

    def policy_arrays(self, arrays, rgb):
        return {"rgb": rgb}


REPRESENTATIONS = ("slots", "flat", "state")  # what a method's ``representation`` may name
# (representation, what) -> its kind; a what not named here takes its representation's kind.
_KINDS = {
    ("state", None): State(),
    ("slots", None): Slots(),
    ("flat", None): Flat(),
    ("flat", "scratch"): Scratch(),
}


def kind_of(method: Method) -> RepresentationKind:
    """A method's kind, from its ``representation`` (and its "what", for Scratch)."""
    return _KINDS.get((method.representation, method.what)) or _KINDS[(method.representation, None)]
