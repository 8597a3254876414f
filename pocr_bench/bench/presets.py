"""The sweeps: which tasks, methods and seeds each preset runs, with the one configuration its
runs share, and the jobs a preset expands to."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace

from ..config import (
    ComputeConfig,
    DataConfig,
    EvaluationConfig,
    PolicyConfig,
    RunConfig,
    TrainConfig,
    WhatConfig,
    with_overrides,
)
from ..errors import UsageError
from . import paper
from .methods import get_method


@dataclass(frozen=True)
class Preset:
    """A sweep: which tasks, methods and seeds, and the one configuration every run shares."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    config: RunConfig
    # The success-vs-demos ablation: these methods on these tasks with each demo count.
    demo_counts: tuple[int, ...] = ()
    demo_methods: tuple[str, ...] = ()
    demo_tasks: tuple[str, ...] = ()
    gpus_per_job: float = 0.0  # requested from Ray per run
    # The key of the named preset this one narrows (`resolve_preset`), so that an invocation on
    # some of a sweep's jobs counts for that sweep's wall time; empty: the preset's own.
    sweep_key: str = ""

    @property
    def collected_demos(self) -> int:
        return max((self.config.data.demos, *self.demo_counts))


# The encoder settings `benchmarks/encode.py` measured fastest on a CPU: 4 images a pass and
# BatchNorm folded (2.0x the slot encoding; embeddings within 1.4e-5 of the reference).
FAST_CPU_ENCODER = WhatConfig(encoder_batch=4, fold_batchnorm=True)


# The CNNs trained from scratch at the CPU's scale: 64² inputs, 8 channels in the first layer.
SMALL_CNN = PolicyConfig(scratch_image_size=64, scratch_width=8)

# The study's runs: 100 demos, 3000 steps, one evaluation of 50 rollouts at the end.
STUDY_CONFIG = RunConfig(
    data=DataConfig(demos=100),
    train=TrainConfig(steps=3000),
    policy=SMALL_CNN,
    what=FAST_CPU_ENCODER,
    evaluation=EvaluationConfig(every=3000, episodes=50, final_episodes=50),
)

# The paper's rows that need official checkpoints: listed so that a table shows them as skipped.
PAPER_ROWS = ("pocr/sam-liv", "liv")
# The appendix's demo-count figure: every count for each of these.
SUPPLEMENT_METHODS = (
    "state",
    "pocr/gt-effnet",
    "pocr/felzenszwalb-effnet",
    "pocr/gt-none",
    "effnet",
    "scratch",
    "vima/gt",
)
PAPER_RNN_ROWS = ("pocr/sam-liv/rnn", "liv/rnn", "r3m/rnn", "imagenet/rnn")


PRESETS = {
    "smoke": Preset(
        ("pick_up_cup",),
        ("state", "pocr/gt-effnet", "effnet", "scratch", "vima/gt", "pocr/gt-effnet/rnn", "pocr/sam-liv"),
        (0,),
        RunConfig(
            data=DataConfig(demos=4),
            train=TrainConfig(steps=120),
            policy=SMALL_CNN,
            evaluation=EvaluationConfig(every=60, episodes=2, final_episodes=2),
        ),
    ),
    # Sized for under 10 minutes on 2 CPU cores: a sanity-scale comparison, not the paper's
    # protocol. One task, the one that separates the representations (with the unseen-distractor
    # evaluation); 25 demos, where the `state` ceiling already reaches about 85 %.
    "default": Preset(
        ("pick_up_cup",),
        (
            "state",
            "pocr/gt-effnet",
            "pocr/gt-none",
            "pocr/felzenszwalb-effnet",
            "effnet",
            "scratch",
            "vima/gt",
            *PAPER_ROWS,
        ),
        (0,),
        RunConfig(
            data=DataConfig(demos=25),
            train=TrainConfig(steps=1500),
            policy=SMALL_CNN,
            what=FAST_CPU_ENCODER,
            evaluation=EvaluationConfig(every=1500, episodes=20, final_episodes=20),
        ),
        demo_counts=(10,),
        demo_methods=("state", "pocr/gt-effnet"),
        demo_tasks=("pick_up_cup",),
    ),
    # The comparison at this machine's scale: the paper's seven tasks (and pick_up_cup's
    # unseen-distractor variant), 100 demos, 3 seeds, 50 final rollouts.
    "study": Preset(
        paper.TASKS,
        (
            "state",
            "pocr/gt-effnet",
            "pocr/felzenszwalb-effnet",
            "pocr/felzenszwalb-effnet/no-screen",
            "pocr/felzenszwalb-none",
            "pocr/felzenszwalb-effnet/centroid",
            "pocr/felzenszwalb-effnet/no-loc",
            "pocr/gt-none",
            "pocr/gt-scratch",
            "pocr/felzenszwalb-scratch",
            "effnet",
            "scratch",
            "vima/gt",
            "pocr/sam-liv",
            "pocr/sam-none",
            "pocr/gt-liv",
            "liv",
            "r3m",
            "imagenet",
        ),
        (0, 1, 2),
        STUDY_CONFIG,
    ),
    # Why VIMA-GT beats POCR on these tasks, part by part: VIMA's transformer on the frozen
    # slot embeddings, VIMA's trained crop CNN as the slot MLP's "what", and slot attention on
    # the frozen slots; with the two rows they sit between. The study's configuration, so that
    # in the study's folder the rows it shares with it are read back, not run again.
    "vima-ablation": Preset(
        ("phone_on_base", "stack_wine", "put_rubbish_in_bin"),
        ("vima/gt", "vima/gt-effnet", "pocr/gt-crops", "pocr/gt-effnet/attention", "pocr/gt-effnet"),
        (0, 1, 2),
        STUDY_CONFIG,
    ),
    # The paper's appendix at this machine's scale, on the study's configuration (so that in the
    # study's folder its 100-demo cells are read back, not run again): success against the
    # number of demos on its two tasks, and the BC-RNN table on pick_up_cup.
    "supplement": Preset(
        ("pick_up_cup", "put_rubbish_in_bin"),
        SUPPLEMENT_METHODS,
        (0, 1, 2),
        STUDY_CONFIG,
        demo_counts=(10, 25, 50),
        demo_methods=SUPPLEMENT_METHODS,
        demo_tasks=("pick_up_cup", "put_rubbish_in_bin"),
    ),
    # The appendix's BC-RNN table on pick_up_cup, with each recurrent row's MLP twin (in the
    # study's folder, read back from the study).
    "bc-rnn": Preset(
        ("pick_up_cup",),
        (
            "pocr/gt-effnet/rnn",
            "pocr/felzenszwalb-effnet/rnn",
            "effnet/rnn",
            *PAPER_RNN_ROWS,
            "pocr/gt-effnet",
            "pocr/felzenszwalb-effnet",
            "effnet",
        ),
        (0, 1, 2),
        STUDY_CONFIG,
    ),
    "paper": Preset(
        paper.TASKS,
        (
            "state",
            "pocr/sam-liv",
            "pocr/sam-r3m",
            "pocr/sam-imagenet",
            "pocr/sam-scratch",
            "pocr/sam-none",
            "pocr/sam-none/centroid",
            "pocr/sam-liv/centroid",
            "pocr/sam-liv/no-loc",
            "pocr/sam-r3m/no-loc",
            "pocr/sam-imagenet/no-loc",
            "pocr/sam-scratch/no-loc",
            "pocr/sam-liv/no-screen",
            "pocr/gt-liv",
            "liv",
            "r3m",
            "imagenet",
            "scratch",
            "vima/gt",
            "pocr/sam-liv/rnn",
            "liv/rnn",
            "r3m/rnn",
            "imagenet/rnn",
        ),
        (0, 1, 2),
        # On a GPU the encoders take 10 rollouts' slots in one batch, not 10 small ones.
        RunConfig(
            data=DataConfig(demos=100),
            train=TrainConfig(steps=250_000),
            evaluation=EvaluationConfig(every=25_000, episodes=100, final_episodes=100, parallel_episodes=10),
            compute=ComputeConfig(device="cuda"),
        ),
        demo_counts=(10, 25, 50),
        demo_methods=("pocr/sam-liv", "liv", "r3m", "imagenet", "scratch"),
        demo_tasks=("pick_up_cup", "put_rubbish_in_bin"),
        gpus_per_job=0.25,
    ),
}


@dataclass(frozen=True)
class Job:
    task: str
    method: str
    seed: int
    demos: int


def jobs_of(preset: Preset) -> list[Job]:
    demos = preset.config.data.demos
    # Seed by seed: a sweep stopped early has every method on every task with the same seeds.
    jobs = [Job(t, m, s, demos) for s in preset.seeds for t in preset.tasks for m in preset.methods]
    jobs += [
        Job(t, m, s, n)
        for t in preset.demo_tasks
        for m in preset.demo_methods
        for s in preset.seeds
        for n in preset.demo_counts
        if n != demos
    ]
    return jobs


def preset_key(preset: Preset) -> str:
    """What names a sweep among those sharing a run folder: a digest of its jobs (tasks,
    methods, seeds, demo counts) and its configuration's digest (which settings added later
    leave as it was). A preset narrowed from a named one has that one's key."""
    if preset.sweep_key:
        return preset.sweep_key
    jobs = {
        "jobs": [asdict(job) for job in jobs_of(preset)],
        "config": preset.config.digest(),
        "gpus_per_job": preset.gpus_per_job,
    }
    return hashlib.sha256(json.dumps(jobs, sort_keys=True).encode()).hexdigest()[:16]


def resolve_preset(
    preset_name: str, tasks=None, methods=None, seeds=None, overrides=(), demo_counts=None
) -> Preset:
    """The named preset, narrowed to ``tasks`` / ``methods`` / ``seeds`` (and the demo-count
    ablation to ``demo_counts``) and with ``--set`` ``overrides`` (``KEY=VALUE``) applied to its
    configuration."""
    if preset_name not in PRESETS:
        raise UsageError(f"unknown preset {preset_name!r}: choose one of {', '.join(PRESETS)}")
    for method in methods or ():  # every command that narrows a preset: one unknown name is exit 2
        get_method(method)
    preset = PRESETS[preset_name]
    preset = replace(
        preset,
        tasks=tuple(tasks or preset.tasks),
        methods=tuple(methods or preset.methods),
        seeds=tuple(preset.seeds if seeds is None else seeds),
        config=with_overrides(preset.config, overrides),
    )
    if tasks or methods:  # an explicit selection narrows the demo-count ablation too
        preset = replace(
            preset,
            demo_tasks=tuple(t for t in preset.demo_tasks if t in preset.tasks),
            demo_methods=tuple(m for m in preset.demo_methods if m in preset.methods),
        )
    if demo_counts is not None:
        unknown = sorted(set(demo_counts) - set(preset.demo_counts) - {preset.config.data.demos})
        if unknown:
            known = ", ".join(map(str, preset.demo_counts)) or "none"
            raise UsageError(
                f"--demo-counts {unknown[0]}: not a demo count of the {preset_name} preset; its ablation's "
                f"are {known}, beside the main {preset.config.data.demos}"
            )
        # The main count's jobs stay: they are the other end of every demo-count comparison.
        preset = replace(preset, demo_counts=tuple(n for n in preset.demo_counts if n in demo_counts))
    # Some of the named sweep's jobs, under its configuration: an invocation of the same sweep.
    whole = replace(PRESETS[preset_name], config=preset.config)
    jobs, whole_jobs = jobs_of(preset), jobs_of(whole)
    if jobs != whole_jobs and set(jobs) <= set(whole_jobs):
        preset = replace(preset, sweep_key=preset_key(whole))
    return preset
