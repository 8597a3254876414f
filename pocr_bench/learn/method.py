"""A method as the learner sees it: a representation (object slots from a where and a what, a
flat image embedding, or the ``state`` ceiling) and a policy, with what its registries say of
them. The methods compared are listed in :mod:`pocr_bench.bench.methods`; this type sits here so
that the learner can name what it is given."""

from __future__ import annotations

from dataclasses import dataclass

from ..registry import ENCODERS, POLICIES, SEGMENTERS
from ..what import weights as W
from ..where import reads_ground_truth
from .kinds import kind_of

TRAINED_WHATS = ("scratch", "crops")  # learned with the policy, from pixels: no checkpoint


@dataclass(frozen=True)
class Method:
    name: str
    representation: str  # "slots" | "flat" | "state"
    what: str  # a frozen encoder (registry.ENCODERS), one of TRAINED_WHATS, or "poses" (state)
    where: str = "gt"  # segmenter, for slot methods
    location: str = "bbox"
    screening: bool | None = None
    policy: str = "slot_mlp"  # a policy (registry.POLICIES)
    paper_row: str = ""  # the row of the paper's tables this method reproduces

    @property
    def kind(self):
        """Its :class:`~pocr_bench.learn.kinds.RepresentationKind`: how its frames are encoded,
        observed and given to the policy."""
        return kind_of(self)

    @property
    def encoder(self):
        """The registry entry of its frozen encoder; None for a learned "what" or the ceiling."""
        return ENCODERS.get(self.what) if self.kind.uses_encoder and self.what not in TRAINED_WHATS else None

    def weights(self) -> list[str]:
        """Official checkpoints this method needs, from the registries of its encoder and its
        segmenter (an embedded file, like EfficientNet-Lite0's, is none a user must bring)."""
        needed = []
        if self.encoder is not None and self.encoder.weights:
            needed.append(self.encoder.weights)
        if self.kind.has_slots and SEGMENTERS.get(self.where).weights:
            needed.append(SEGMENTERS.get(self.where).weights)
        return [name for name in needed if W.get(name).package is None]

    @property
    def reads_ground_truth(self) -> bool:
        """Whether its slots' masks are the simulator's own (an oracle segmenter): nothing to
        cache, nothing to score against the ground truth."""
        return self.kind.has_slots and reads_ground_truth(self.where)

    @property
    def trains_on_pixels(self) -> bool:
        """Whether its policy trains a CNN on images at every step (Scratch, VIMA's crops)."""
        return bool(POLICIES.get(self.policy).info.get("pixels", False))

    @property
    def recurrent(self) -> bool:
        return POLICIES.get(self.policy).target.recurrent

    @property
    def frozen_dim(self) -> int:
        """Width of the frozen embedding in each slot or flat feature (0: none, or learned)."""
        return self.encoder.output_dim if self.encoder is not None else 0
