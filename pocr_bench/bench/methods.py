"""Every representation compared, as data: each row of the paper's tables is an entry here.

A method is a representation (object slots from a where + what pipeline, a flat whole-image
feature, or the privileged ``state`` ceiling: the task objects' poses from the simulator) and a
policy. Methods whose checkpoints are missing are reported as skipped by the
runner, never dropped or faked.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import UsageError

TRAINED_WHATS = ("scratch", "crops")  # learned with the policy, from pixels: no checkpoint
CHECKPOINTED_WHATS = ("liv", "r3m", "imagenet")  # frozen encoders whose official weights a user brings


@dataclass(frozen=True)
class Method:
    name: str
    representation: str          # "slots" | "flat" | "state"
    what: str                    # a frozen encoder (pocr_bench.what.ENCODERS), one of TRAINED_WHATS, or "poses" (state)
    where: str = "gt"            # segmenter, for slot methods
    location: str = "bbox"
    screening: bool | None = None
    policy: str = "slot_mlp"     # one of pocr_bench.learn.policies.POLICIES
    paper_row: str = ""          # the row of the paper's tables this method reproduces

    def weights(self) -> list[str]:
        """Official checkpoints this method needs (the embedded EfficientNet needs none)."""
        needed = [self.what] if self.what in CHECKPOINTED_WHATS else []
        if self.representation == "slots" and self.where == "sam":
            from ..where.sam import SamConfig

            needed.append(SamConfig().weights_name)  # the variant the segmenter loads
        return needed

    @property
    def frozen_dim(self) -> int:
        """Width of the frozen embedding in each slot or flat feature (0: none, or learned)."""
        from ..what import OUTPUT_DIMS

        return OUTPUT_DIMS.get(self.what, 0) if self.representation in ("slots", "flat") else 0


def _slots(name, where, what, location="bbox", screening=None, policy="slot_mlp", paper_row=""):
    return Method(name, "slots", what, where, location, screening, policy, paper_row)


def _flat(name, what, policy="flat_mlp", paper_row=""):
    return Method(name, "flat", what, policy=policy, paper_row=paper_row)


METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        # The ceiling: privileged object poses through the same head and loops.
        Method("state", "state", "poses", policy="flat_mlp"),
        # Embedded: run here with no download.
        _slots("pocr/gt-effnet", "gt", "effnet"),
        _slots("pocr/gt-effnet/attention", "gt", "effnet", policy="slot_attention"),
        _slots("pocr/gt-effnet/centroid", "gt", "effnet", location="centroid"),
        _slots("pocr/gt-effnet/no-loc", "gt", "effnet", location="none"),
        _slots("pocr/gt-effnet/rnn", "gt", "effnet", policy="rnn"),
        _slots("pocr/felzenszwalb-effnet", "felzenszwalb", "effnet"),
        _slots("pocr/felzenszwalb-effnet/no-screen", "felzenszwalb", "effnet", screening=False),
        _slots("pocr/felzenszwalb-effnet/centroid", "felzenszwalb", "effnet", location="centroid"),
        _slots("pocr/felzenszwalb-effnet/no-loc", "felzenszwalb", "effnet", location="none"),
        _slots("pocr/felzenszwalb-none", "felzenszwalb", "none"),
        _slots("pocr/gt-none", "gt", "none"),
        _slots("pocr/gt-scratch", "gt", "scratch", policy="scratch_slots"),
        _flat("effnet", "effnet"),
        _flat("effnet/rnn", "effnet", policy="rnn"),
        _flat("scratch", "scratch", policy="scratch_flat", paper_row="Scratch"),
        _slots("vima/gt", "gt", "crops", policy="vima", paper_row="VIMA (GT masks)"),
        # The paper's rows (need the official checkpoints).
        _slots("pocr/sam-liv", "sam", "liv", paper_row="SAM-LIV"),
        _slots("pocr/sam-r3m", "sam", "r3m", paper_row="SAM-R3M"),
        _slots("pocr/sam-imagenet", "sam", "imagenet", paper_row="SAM-ImageNet"),
        _slots("pocr/sam-scratch", "sam", "scratch", policy="scratch_slots", paper_row="SAM-Scratch"),
        _slots("pocr/sam-none", "sam", "none", paper_row="SAM-None"),
        _slots("pocr/sam-none/centroid", "sam", "none", location="centroid", paper_row="SAM (centroid)"),
        _slots("pocr/sam-liv/centroid", "sam", "liv", location="centroid", paper_row="SAM-LIV (centroid)"),
        _slots("pocr/sam-liv/no-loc", "sam", "liv", location="none", paper_row="SAM-LIV -bbox"),
        _slots("pocr/sam-r3m/no-loc", "sam", "r3m", location="none", paper_row="SAM-R3M -bbox"),
        _slots("pocr/sam-imagenet/no-loc", "sam", "imagenet", location="none", paper_row="SAM-ImageNet -bbox"),
        _slots("pocr/sam-scratch/no-loc", "sam", "scratch", location="none", policy="scratch_slots", paper_row="SAM-Scratch -bbox"),
        _slots("pocr/sam-liv/no-screen", "sam", "liv", screening=False),
        _slots("pocr/sam-liv/attention", "sam", "liv", policy="slot_attention"),
        _slots("pocr/gt-liv", "gt", "liv", paper_row="GT-LIV"),
        _slots("pocr/sam-liv/rnn", "sam", "liv", policy="rnn", paper_row="BC-RNN POCR (SAM-LIV)"),
        _flat("liv", "liv", paper_row="LIV"),
        _flat("r3m", "r3m", paper_row="R3M"),
        _flat("imagenet", "imagenet", paper_row="ImageNet"),
        _flat("liv/rnn", "liv", policy="rnn", paper_row="BC-RNN LIV"),
        _flat("r3m/rnn", "r3m", policy="rnn", paper_row="BC-RNN R3M"),
        _flat("imagenet/rnn", "imagenet", policy="rnn", paper_row="BC-RNN ImageNet"),
    ]
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise UsageError(f"unknown method {name!r}: choose from {', '.join(METHODS)}")
    return METHODS[name]
