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

    python benchmarks/run_profile.py --before DIR [--methods ...]

With ``--before DIR`` (a checkout of earlier code, e.g. ``git worktree add DIR <commit>``), each
method's run is made twice from the same demo file, by DIR's code and by this checkout's, one
after the other, each in a fresh process and a fresh run folder: the table gives both sides'
parts in seconds, the train + eval and encoding times as ratios, and whether the rows are the
same (the config hash, every final rollout's outcome, the curve, the first keyframe's error,
the final loss). ``--repeats N``: N runs a side, taking turns to go first, the faster kept.
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
# A side of a comparison runs another checkout's code: "--code DIR" comes before anything else.
CODE = Path(sys.argv[sys.argv.index("--code") + 1]).resolve() if "--code" in sys.argv else HERE
sys.path.insert(0, str(CODE))

from pocr_bench.bench.methods import get_method  # noqa: E402
from pocr_bench.bench.presets import Job, resolve_preset  # noqa: E402
from pocr_bench.bench.run import ensure_demos, run_one  # noqa: E402
from pocr_bench.errors import UsageError  # noqa: E402
from pocr_bench.learn import evaluate, policies, train  # noqa: E402
from pocr_bench.sim.pybullet_backend import PyBulletBackend  # noqa: E402
from pocr_bench.task.spec import load_task  # noqa: E402
from pocr_bench.what.dino import DinoV2Small  # noqa: E402
from pocr_bench.what.efficientnet import EfficientNetLite0  # noqa: E402
from pocr_bench.what.encoder import Encoder  # noqa: E402
from pocr_bench.where.gt import GroundTruthSegmenter  # noqa: E402
from pocr_bench.where.pipeline import WherePipeline  # noqa: E402
from pocr_bench.where.sam import SamSegmenter  # noqa: E402
from pocr_bench.where.weightfree import FelzenszwalbSegmenter  # noqa: E402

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


def profile(preset_name: str, task: str, methods: list[str], demos: Path | None = None) -> dict:
    """Each method's run, its parts (s) and what its row says. ``demos``: a run folder whose
    ``demos`` holds the task's demo file, copied into each run's own folder (default: collected
    here first)."""
    preset = resolve_preset(preset_name, tasks=[task], methods=methods, seeds=[0])
    clocks = instrument()
    runs = {}
    with tempfile.TemporaryDirectory(prefix="pocr-bench-profile-") as root:
        if demos is None:
            demos = Path(root) / "demos-only"
            ensure_demos(task, preset, demos)
        for method in methods:
            out = Path(root) / method.replace("/", "+")
            shutil.copytree(demos / "demos", out / "demos")
            clocks.seconds.clear()
            start = time.perf_counter()
            row = run_one(preset, Job(task, method, 0, preset.config.data.demos), out)
            total = time.perf_counter() - start
            if row.get("status") != "done":
                print(f"  {method}: {row.get('status')} ({row.get('reason', '')})", flush=True)
                continue
            parts = {part: clocks.seconds.get(part, 0.0) for part in PARTS}
            parts["other"] = total - sum(parts.values())
            runs[method] = {"seconds": total, "parts": parts, "timings": row["timings"], "row": same_row(row)}
            runs[method]["code"] = str(Path(sys.modules["pocr_bench"].__file__).resolve().parent.parent)
            print(f"  {method}: {total:.1f} s", flush=True)
    return runs


def same_row(row: dict) -> dict:
    """What must not change when only the speed does."""
    keys = ("config_hash", "final_rollouts", "curve", "first_keyframe_error_m", "final_loss", "frames")
    return {key: row.get(key) for key in keys}


def compare(before: Path, preset_name: str, task: str, methods: list[str], repeats: int = 1) -> None:
    """Each method run by ``before``'s code and by this checkout's, ``repeats`` times each, one
    process a run, from one demo file; prints both sides' parts (of the faster run) and the ratios."""
    preset = resolve_preset(preset_name, tasks=[task], methods=methods, seeds=[0])
    with tempfile.TemporaryDirectory(prefix="pocr-bench-compare-") as root:
        demos = Path(root)
        ensure_demos(task, preset, demos)
        sides = {"before": {}, "after": {}}
        for method in methods:
            order = [("before", before.resolve()), ("after", HERE)]
            for repeat in range(repeats):  # the sides take turns going first; the faster run of each is kept
                for side, code in order[:: 1 if repeat % 2 == 0 else -1]:
                    report = demos / f"{side}.json"
                    command = [sys.executable, __file__, "--code", str(code), "--methods", method]
                    command += ["--task", task, "--preset", preset_name, "--demos", str(demos)]
                    print(f"{side}: {method}", flush=True)
                    subprocess.run(command + ["--json", str(report)], check=True, cwd=code)
                    ran = json.loads(report.read_text()).get(method)
                    if ran is None:
                        continue
                    assert Path(ran["code"]) == code, "a side ran the other's code"
                    kept = sides[side].get(method)
                    if kept is not None and kept["row"] != ran["row"]:
                        raise SystemExit(f"{method}: {side}'s code gave two different rows in two runs")
                    if kept is None or ran["seconds"] < kept["seconds"]:
                        sides[side][method] = ran
    print(f"\n{task}, the {preset_name} preset's settings, one worker: seconds, before -> after")
    header = PARTS + ["other", "encode", "train + eval", "speed-up: encode, train + eval, run", "rows"]
    print("| method | " + " | ".join(header) + " |")
    print("|---" * (len(header) + 1) + "|")
    for method in methods:
        old, new = sides["before"].get(method), sides["after"].get(method)
        if old is None or new is None:
            print(f"| `{method}` | not done on both sides |")
            continue
        cells = [f"{old['parts'][p]:.1f} → {new['parts'][p]:.1f}" for p in PARTS + ["other"]]
        for key in ("encode_s", "train_eval_s"):
            cells.append(f"{old['timings'][key]:.1f} → {new['timings'][key]:.1f}")
        spent = [(old["timings"][k], new["timings"][k]) for k in ("encode_s", "train_eval_s")]
        spent.append((old["seconds"], new["seconds"]))
        # under a second on both sides (nothing to encode): no ratio worth printing
        cells.append(", ".join(f"{a / b:.2f}x" if max(a, b) >= 1 else "-" for a, b in spent))
        cells.append("same" if old["row"] == new["row"] else "DIFFER")
        print(f"| `{method}` | " + " | ".join(cells) + " |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--methods", nargs="+", help="default: the preset's (one of each family in `default`)"
    )
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--before", type=Path, help="a checkout of earlier code to compare with")
    parser.add_argument(
        "--repeats", type=int, default=1, help="with --before: runs per side, the faster kept"
    )
    # One side of a comparison, run by compare(): whose code, the demos, where its figures go.
    parser.add_argument("--code", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--demos", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--json", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats}: must be at least 1")
    if args.before is not None and not (args.before / "pocr_bench").is_dir():
        parser.error(f"--before {args.before}: not a checkout of this project (no pocr_bench folder in it)")
    try:  # a bad name is one line, before any demo is collected
        methods = args.methods or list(resolve_preset(args.preset).methods)
        for method in methods:
            get_method(method)
        load_task(args.task)
    except UsageError as error:
        parser.error(str(error))
    if args.before is not None:
        compare(args.before, args.preset, args.task, methods, args.repeats)
        return
    runs = profile(args.preset, args.task, methods, args.demos)
    if args.json is not None:
        args.json.write_text(json.dumps(runs))
        return
    columns = PARTS + ["other"]
    print(
        f"\nwhere a run's time goes, {args.task}, the {args.preset} preset's settings, one worker (% of the run):"
    )
    print("| method | " + " | ".join(columns) + " | run (s) |")
    print("|---" * (len(columns) + 2) + "|")
    for method, run in runs.items():
        cells = " | ".join(f"{100 * run['parts'][c] / run['seconds']:.1f}" for c in columns)
        print(f"| `{method}` | {cells} | {run['seconds']:.0f} |")


if __name__ == "__main__":
    main()
