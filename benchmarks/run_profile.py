"""Where a run's time goes: each method family's run split into the parts a cut could target.

    python benchmarks/run_profile.py [--methods ...] [--task pick_up_cup] [--preset default]

One run per method on one task, in this process, one after another, at the preset's settings
(default: the `default` preset, 25 demos, 1500 gradient steps, 20 + 20 final rollouts), from a
demo file collected beforehand. Each part is the time spent inside its functions and not inside
another part's (a clock per part that stops while an inner part runs):

- physics: the simulator's step (``PyBulletBackend.step_physics``);
- rendering: the camera frames (``PyBulletBackend.render``);
- where: segmenting and binding slots (``WherePipeline.__call__``: proposals, screening, NMS,
  the matching; the segmenters' ``propose`` and the ROI features' ``dense_features`` wherever
  they are called, the demos' proposals and a batch of rollout frames included);
- what: the frozen encoder (``Encoder.encode``), on the demos and in rollouts;
- policy forward: the policy acting in rollouts (``Policy.act``, a Scratch or VIMA CNN included);
- gradient steps: the training loop but its evaluations (forward, backward, optimiser);
- rollout rest: the rollout loop but the parts above (IK, the controller, success checks);
- other: the run's remainder (reading demos, building the policy, caches, the row).

The table prints each part's share of the run and the run's seconds. Nothing is written.
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

PARTS = ["physics", "rendering", "where", "what", "policy forward", "gradient steps", "rollout rest"]


class ExclusiveClocks:
    """Seconds per part, each counted only while none of its inner parts runs."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[tuple[str, float]] = []

    def wrap(self, owner, name: str, part: str) -> None:
        original = getattr(owner, name)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            now = time.perf_counter()
            if self._stack:  # the outer part pauses
                outer, since = self._stack[-1]
                self.seconds[outer] += now - since
            self._stack.append((part, now))
            try:
                return original(*args, **kwargs)
            finally:
                _, since = self._stack.pop()
                now = time.perf_counter()
                self.seconds[part] += now - since
                if self._stack:
                    self._stack[-1] = (self._stack[-1][0], now)

        setattr(owner, name, timed)


def _with_subclasses(cls) -> list[type]:
    return [cls] + [sub for child in cls.__subclasses__() for sub in _with_subclasses(child)]


def instrument() -> ExclusiveClocks:
    from pocr_bench.learn import evaluate, policies, train
    from pocr_bench.sim.pybullet_backend import PyBulletBackend
    from pocr_bench.what.dino import DinoV2Small
    from pocr_bench.what.efficientnet import EfficientNetLite0
    from pocr_bench.what.encoder import Encoder
    from pocr_bench.where.gt import GroundTruthSegmenter
    from pocr_bench.where.pipeline import WherePipeline
    from pocr_bench.where.sam import SamSegmenter
    from pocr_bench.where.weightfree import FelzenszwalbSegmenter

    clocks = ExclusiveClocks()
    clocks.wrap(PyBulletBackend, "step_physics", "physics")
    clocks.wrap(PyBulletBackend, "render", "rendering")
    clocks.wrap(WherePipeline, "__call__", "where")
    for segmenter in (GroundTruthSegmenter, FelzenszwalbSegmenter, SamSegmenter):
        clocks.wrap(segmenter, "propose", "where")  # the demos' proposals are made outside a pipeline
    for featurizer in (EfficientNetLite0, DinoV2Small):
        clocks.wrap(featurizer, "dense_features", "where")  # batched over frames outside one too
    clocks.wrap(Encoder, "encode", "what")
    for policy in _with_subclasses(policies.Policy):
        if "act" in vars(policy):  # the recurrent policy acts with its own
            clocks.wrap(policy, "act", "policy forward")
    clocks.wrap(train, "train", "gradient steps")  # looked up by TrainingFrames.train at call time
    clocks.wrap(evaluate, "evaluate", "rollout rest")  # looked up by the Evaluator at call time
    return clocks


def profile(preset_name: str, task: str, methods: list[str]) -> dict[str, dict[str, float]]:
    from pocr_bench.bench.presets import Job, resolve_preset
    from pocr_bench.bench.run import ensure_demos, run_one

    preset = resolve_preset(preset_name, tasks=[task], methods=methods, seeds=[0])
    clocks = instrument()
    shares = {}
    with tempfile.TemporaryDirectory(prefix="pocr-bench-profile-") as root:
        out = Path(root)
        ensure_demos(task, preset, out)
        for method in methods:
            clocks.seconds.clear()
            start = time.perf_counter()
            row = run_one(preset, Job(task, method, 0, preset.config.data.demos), out)
            total = time.perf_counter() - start
            if row.get("status") != "done":
                print(f"  {method}: {row.get('status')} ({row.get('reason', '')})", flush=True)
                continue
            parts = {part: clocks.seconds.get(part, 0.0) for part in PARTS}
            parts["other"] = total - sum(parts.values())
            shares[method] = {"seconds": total} | {part: s / total for part, s in parts.items()}
            print(f"  {method}: {total:.1f} s", flush=True)
    return shares


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--methods", nargs="+", help="default: the preset's (one of each family in `default`)"
    )
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--preset", default="default")
    args = parser.parse_args()
    from pocr_bench.bench.methods import get_method
    from pocr_bench.bench.presets import resolve_preset
    from pocr_bench.errors import UsageError
    from pocr_bench.task.spec import load_task

    try:  # a bad name is one line, before any demo is collected
        methods = args.methods or list(resolve_preset(args.preset).methods)
        for method in methods:
            get_method(method)
        load_task(args.task)
    except UsageError as error:
        parser.error(str(error))
    shares = profile(args.preset, args.task, methods)
    columns = PARTS + ["other"]
    print(
        f"\nwhere a run's time goes, {args.task}, the {args.preset} preset's settings, one worker (% of the run):"
    )
    print("| method | " + " | ".join(columns) + " | run (s) |")
    print("|---" * (len(columns) + 2) + "|")
    for method, row in shares.items():
        cells = " | ".join(f"{100 * row[c]:.1f}" for c in columns)
        print(f"| `{method}` | {cells} | {row['seconds']:.0f} |")


if __name__ == "__main__":
    main()
