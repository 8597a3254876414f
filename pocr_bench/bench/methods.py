"""Every representation compared, as data: each row of the paper's tables is an entry here.

A method is a representation (object slots from a where + what pipeline, a flat whole-image
feature, or the privileged ``state`` ceiling: the task objects' poses from the simulator) and a
policy. Methods whose checkpoints are missing are reported as skipped by the
runner, never dropped or faked.
"""

from __future__ import annotations

import functools
import sys

from ..errors import UsageError
from ..learn.kinds import REPRESENTATIONS
from ..learn.method import TRAINED_WHATS, Method
from ..registry import ENCODERS, POLICIES, SEGMENTERS, plugin_label, plugins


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
        _slots("pocr/felzenszwalb-effnet/rnn", "felzenszwalb", "effnet", policy="rnn"),
        _slots("pocr/felzenszwalb-none", "felzenszwalb", "none"),
        _slots("pocr/gt-none", "gt", "none"),
        _slots("pocr/gt-scratch", "gt", "scratch", policy="scratch_slots"),
        _slots("pocr/felzenszwalb-scratch", "felzenszwalb", "scratch", policy="scratch_slots"),
        _flat("effnet", "effnet"),
        _flat("effnet/rnn", "effnet", policy="rnn"),
        _flat("scratch", "scratch", policy="scratch_flat", paper_row="Scratch"),
        _slots("vima/gt", "gt", "crops", policy="vima", paper_row="VIMA (GT masks)"),
        # Why VIMA's tokens win, part by part: its transformer on frozen embeddings, and its
        # trained crop CNN as the slot MLP's "what" (with pocr/gt-effnet/attention).
        _slots("vima/gt-effnet", "gt", "effnet", policy="vima_frozen"),
        _slots("pocr/gt-crops", "gt", "crops", policy="crop_slots"),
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
        _slots(
            "pocr/sam-imagenet/no-loc", "sam", "imagenet", location="none", paper_row="SAM-ImageNet -bbox"
        ),
        _slots(
            "pocr/sam-scratch/no-loc",
            "sam",
            "scratch",
            location="none",
            policy="scratch_slots",
            paper_row="SAM-Scratch -bbox",
        ),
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
    methods = all_methods()
    if name not in methods:
        raise UsageError(f"unknown method {name!r}: choose from {', '.join(methods)}")
    return methods[name]


@functools.cache
def all_methods() -> dict[str, Method]:
    """The built-in methods, then the installed plugins' (``registry.plugins``). A plugin's method
    that is malformed or takes a built-in name is named in a warning and left out."""
    methods = dict(METHODS)
    for plugin in plugins():
        for method in plugin.methods:
            problem = _malformed(method, methods)
            if problem:
                print(
                    f"pocr-bench: warning: plugin {plugin.name} ({plugin.label}): {problem}; left out",
                    file=sys.stderr,
                )
                continue
            methods[method.name] = method
            _FROM_PLUGIN[method.name] = plugin.label
    return methods


_FROM_PLUGIN: dict[str, str] = {}  # a plugin's method → the plugin's label


def _malformed(method, taken: dict) -> str | None:
    if not isinstance(method, Method):
        return f"{method!r} in its METHODS is not a pocr_bench.bench.methods.Method"
    if method.name in taken:
        return f"its method {method.name!r} clashes with a built-in one"
    if method.representation not in REPRESENTATIONS:
        return f"method {method.name!r} has representation {method.representation!r}: use {', '.join(REPRESENTATIONS)}"
    if method.policy not in POLICIES:
        return f"method {method.name!r} asks for policy {method.policy!r}, which is not registered"
    if method.kind.uses_encoder and method.what not in (*ENCODERS.names(), *TRAINED_WHATS):
        return f"method {method.name!r} asks for encoder {method.what!r}, which is not registered"
    if method.kind.has_slots and method.where not in SEGMENTERS:
        return f"method {method.name!r} asks for segmenter {method.where!r}, which is not registered"
    return None


def plugins_of(method: Method) -> list[str]:
    """The plugins a method's parts come from (its own entry, encoder, segmenter, policy): in its
    runs' hashes and rows, so a new version of one redoes them. Empty for built-in parts."""
    found = {_FROM_PLUGIN.get(method.name)}
    if method.encoder is not None:
        found.add(plugin_label(ENCODERS, method.what))
    if method.kind.has_slots:
        found.add(plugin_label(SEGMENTERS, method.where))
    found.add(plugin_label(POLICIES, method.policy))
    return sorted(label for label in found if label)
