"""Every representation compared, as data: each row of the paper's tables is an entry here.

A method is a representation (object slots from a where + what pipeline, or a flat whole-image
feature) and a policy. Methods whose checkpoints are missing are reported as skipped by the
runner, never dropped or faked.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import UsageError


@dataclass(frozen=True)
class Method:
    name: str
    representation: str          # "slots" | "flat"
    what: str                    # encoder name (see pocr_bench.what.ENCODERS)
    where: str = "gt"            # segmenter, for slot methods
    location: str = "bbox"
    screening: bool | None = None
    policy: str = "slot_mlp"     # "slot_mlp" | "slot_attention" | "flat_mlp"
    paper_row: str = ""

    def weights(self) -> list[str]:
        """Official checkpoints this method needs (the embedded EfficientNet needs none)."""
        needed = [] if self.what in ("effnet", "none") else [self.what]
        if self.representation == "slots" and self.where == "sam":
            needed.append("sam_vit_h")
        return needed


def _slots(name, where, what, location="bbox", screening=None, policy="slot_mlp", paper_row=""):
    return Method(name, "slots", what, where, location, screening, policy, paper_row)


def _flat(name, what, paper_row=""):
    return Method(name, "flat", what, policy="flat_mlp", paper_row=paper_row)


METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        # Embedded: run here with no download.
        _slots("pocr/gt-effnet", "gt", "effnet"),
        _slots("pocr/gt-effnet/attention", "gt", "effnet", policy="slot_attention"),
        _slots("pocr/felzenszwalb-effnet", "felzenszwalb", "effnet"),
        _slots("pocr/gt-none", "gt", "none"),
        _flat("effnet", "effnet"),
        # The paper's rows (need the official checkpoints).
        _slots("pocr/sam-liv", "sam", "liv", paper_row="SAM-LIV"),
        _slots("pocr/sam-r3m", "sam", "r3m", paper_row="SAM-R3M"),
        _slots("pocr/sam-imagenet", "sam", "imagenet", paper_row="SAM-ImageNet"),
        _slots("pocr/sam-none", "sam", "none", paper_row="SAM"),
        _slots("pocr/sam-liv/centroid", "sam", "liv", location="centroid", paper_row="SAM-LIV (centroid)"),
        _slots("pocr/sam-liv/no-loc", "sam", "liv", location="none", paper_row="SAM-LIV -bbox"),
        _slots("pocr/sam-liv/no-screen", "sam", "liv", screening=False, paper_row="SAM-LIV (no screening)"),
        _slots("pocr/gt-liv", "gt", "liv", paper_row="GT-LIV"),
        _flat("liv", "liv", paper_row="LIV"),
        _flat("r3m", "r3m", paper_row="R3M"),
        _flat("imagenet", "imagenet", paper_row="ImageNet"),
    ]
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise UsageError(f"unknown method {name!r}: choose from {', '.join(METHODS)}")
    return METHODS[name]
