"""The order a sweep's runs are started in: longest first, and never two runs of one encoding
at once.

A run's result does not depend on when it starts (each run seeds itself), so the order is free
to serve the wall clock. Two things cost it:

- a long run started last keeps one worker busy while the others idle at the tail, so runs start
  longest first (within each seed, so that a sweep stopped early still has every method on every
  task with the same seeds);
- runs that share an encoding (the location variants of one segmenter and encoder, every seed and
  demo count of it) wait for whichever of them started encoding, so a worker that picks the
  second while the first is encoding idles: it takes the next run that does not wait instead.
"""

from __future__ import annotations

from typing import Hashable

from .methods import Method

# Rough seconds per run of the study preset on one core (100 demos, 3000 steps, 50 rollouts),
# read off its rows' stage timings: only their order matters.
_ENCODE_S = {"segmenter": 600, "segmenter-none": 150, "gt": 300, "gt-none": 30, "flat": 40}
_TRAIN_EVAL_S = {
    "pixels": 300,
    "segmenter": 170,
    "segmenter-none": 140,
    "gt": 120,
    "gt-none": 80,
    "flat": 80,
    "state": 60,
}


def encoding_key(method: Method, task: str) -> Hashable | None:
    """What the run's encoded frames are cached under, shared by every run that reads them; None
    where the run encodes nothing (the ceiling, and policies that learn from the pixels)."""
    if method.trains_on_pixels or not method.kind.uses_encoder:
        return None
    if method.kind.has_slots:
        return (task, "slots", method.where, method.screening, method.what)
    return (task, "flat", method.what)


def _kind(method: Method) -> str:
    """The cost class of a method's runs (the keys of the costs above)."""
    if not method.kind.has_slots:
        return method.representation
    kind = "gt" if method.reads_ground_truth else "segmenter"
    embeds_nothing = method.encoder is not None and method.encoder.output_dim == 0  # the "none" what
    return f"{kind}-none" if embeds_nothing else kind


def estimated_seconds(method: Method, encodes: bool) -> float:
    """A run's rough cost, its encoding included when ``encodes`` (it is the first of its key)."""
    kind = _kind(method)
    train = _TRAIN_EVAL_S["pixels" if method.trains_on_pixels else kind]
    if not encodes:
        return train
    encode = _ENCODE_S[kind]
    # Without screening the segmenter's background regions are encoded too: about 3x the masks.
    return train + encode * (3 if method.screening is False else 1)


def run_order(items: list, job_of, method_of, seed_order: list) -> list:
    """``items`` in start order: seed by seed, longest first. ``job_of(item)`` is its job (with
    .task, .method, .seed), ``method_of(name)`` a method by name."""
    claimed: set = set()
    cost = []
    for item in items:
        job = job_of(item)
        method = method_of(job.method)
        key = encoding_key(method, job.task)
        cost.append(estimated_seconds(method, key is not None and key not in claimed))
        claimed.add(key)
    order = sorted(range(len(items)), key=lambda i: (seed_order.index(job_of(items[i]).seed), -cost[i]))
    return [items[i] for i in order]


class Dispatcher:
    """Hands out runs in start order, holding back a run while another run of its encoding is
    still in progress (and not yet known to have written it)."""

    def __init__(self, ordered: list, key_of):
        self.waiting = list(ordered)
        self.key_of = key_of
        self.encoding: dict[Hashable, int] = {}  # key -> runs of it in progress
        self.encoded: set = set()

    def __bool__(self) -> bool:
        return bool(self.waiting)

    def next(self):
        """The first waiting run whose encoding no running run is making; if every waiting run
        waits on one, the first (it blocks on the cache, as it would have anyway)."""
        chosen = next(
            (
                i
                for i, item in enumerate(self.waiting)
                if (key := self.key_of(item)) is None or key in self.encoded or key not in self.encoding
            ),
            0,
        )
        item = self.waiting.pop(chosen)
        key = self.key_of(item)
        if key is not None:
            self.encoding[key] = self.encoding.get(key, 0) + 1
        return item

    def finished(self, item) -> None:
        key = self.key_of(item)
        if key is not None:
            self.encoding[key] -= 1
            self.encoded.add(key)
