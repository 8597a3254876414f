"""The paper's claims, each tested on a sweep's rows with the difference of final success and its
95 % interval, with the paper's own pairing of rows where this package has them.

A claim compares two sides (each a method on the same tasks, evaluated on the same rollout
seeds). Its verdict: "holds" when the difference's interval lies above zero and every training
seed's difference is positive, "does not hold" when the interval lies below zero and every
seed's is negative, "inconclusive" otherwise. The interval resamples the training seeds and the
rollouts (:mod:`pocr_bench.bench.stats`); the verdicts the seeds' resampling changes are listed.
A claim of a small gap has a verdict on its size too. Claims whose methods are missing from the
rows are left out; the binding accuracy claim reads segcheck reports instead.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass

from ..config import RunConfig
from ..learn.policies import CNN_SETTINGS
from ..registry import POLICIES
from ..where import reads_ground_truth, screens
from .explain import cell_table, sentence
from .methods import get_method
from .rows import ResultRow
from .segcheck import most_missed
from .stats import Aggregates, Estimate, aggregates, estimate, paired_difference, pooled_difference


@dataclass(frozen=True)
class Claim:
    key: str
    text: str
    better: str  # the side the paper says is higher
    worse: str
    paper: str  # the paper's figures for the corresponding rows
    novel: bool = False  # compare the drop under unseen distractors (in-distribution − novel) instead
    # The paper's own gap, where it calls it small: the claim then has a verdict on the size too.
    paper_gap: float | None = None
    # Compare the gain in success from this many demos to the rows' main count instead.
    gain_from: int | None = None


CLAIMS = (
    Claim(
        "i",
        'POCR beats its flat counterpart with the same "what" (GT masks)',
        "pocr/gt-effnet",
        "effnet",
        "SAM-LIV 79.3 vs LIV 49.3 (pick_up_cup)",
    ),
    Claim(
        "i",
        'POCR beats its flat counterpart with the same "what" (segmenter masks)',
        "pocr/felzenszwalb-effnet",
        "effnet",
        "SAM-LIV 79.3 vs LIV 49.3 (pick_up_cup)",
    ),
    Claim(
        "ii",
        'A pre-trained "what" beats no "what" under a segmenter\'s masks',
        "pocr/felzenszwalb-effnet",
        "pocr/felzenszwalb-none",
        "SAM-LIV 79.3 vs SAM-None 55.7 (pick_up_cup)",
    ),
    Claim(
        "ii",
        'A pre-trained "what" beats no "what" under GT masks',
        "pocr/gt-effnet",
        "pocr/gt-none",
        "GT-LIV 82.7 vs (no GT-None row)",
    ),
    # The paper's pairing (Table I): a slot "what" trained from scratch, the masks the same.
    Claim(
        "ii",
        'A pre-trained "what" beats a slot CNN trained from scratch (segmenter masks)',
        "pocr/felzenszwalb-effnet",
        "pocr/felzenszwalb-scratch",
        "SAM-LIV 79.3 vs SAM-Scratch 32.7 (pick_up_cup)",
    ),
    Claim(
        "ii",
        'A pre-trained "what" beats a slot CNN trained from scratch (GT masks)',
        "pocr/gt-effnet",
        "pocr/gt-scratch",
        "SAM-LIV 79.3 vs SAM-Scratch 32.7 (pick_up_cup)",
    ),
    # Not the paper's pairing: slots and pre-training at once against a flat CNN.
    Claim(
        "ii-flat",
        'Slots with a pre-trained "what" beat a flat CNN trained from scratch',
        "pocr/felzenszwalb-effnet",
        "scratch",
        "SAM-LIV 79.3 vs Scratch 15.9 (pick_up_cup)",
    ),
    Claim(
        "iii",
        "bbox beats no location",
        "pocr/felzenszwalb-effnet",
        "pocr/felzenszwalb-effnet/no-loc",
        "SAM-LIV bbox 79.3 vs -bbox 63.7 (pick_up_cup)",
    ),
    Claim(
        "iii",
        "bbox beats centroid",
        "pocr/felzenszwalb-effnet",
        "pocr/felzenszwalb-effnet/centroid",
        "SAM-LIV bbox 79.3 vs centroid 74.0 (pick_up_cup)",
    ),
    Claim(
        "iii",
        "centroid beats no location",
        "pocr/felzenszwalb-effnet/centroid",
        "pocr/felzenszwalb-effnet/no-loc",
        "SAM-LIV centroid 74.0 vs -bbox 63.7 (pick_up_cup)",
    ),
    Claim(
        "iv",
        "Ground-truth masks ≥ a segmenter's masks (the paper: a small gap)",
        "pocr/gt-effnet",
        "pocr/felzenszwalb-effnet",
        "GT-LIV 82.7 vs SAM-LIV 79.3 (pick_up_cup)",
        paper_gap=0.034,
    ),
    Claim(
        "v",
        "Foreground screening matters",
        "pocr/felzenszwalb-effnet",
        "pocr/felzenszwalb-effnet/no-screen",
        "SAM-LIV 79.3 with vs 33.0 without screening (pick_up_cup)",
    ),
    Claim(
        "vi",
        "POCR degrades less than flat under unseen distractors (drop: in-distribution − novel)",
        "effnet",
        "pocr/gt-effnet",
        "SAM-LIV 79.3 → 76.0 vs LIV 49.4 → 27.0",
        novel=True,
    ),
    Claim(
        "vi",
        "POCR (segmenter masks) degrades less than flat under unseen distractors",
        "effnet",
        "pocr/felzenszwalb-effnet",
        "SAM-LIV 79.3 → 76.0 vs LIV 49.4 → 27.0",
        novel=True,
    ),
    # The same with a flat policy that learns its own image features: off the floor where the
    # frozen flat feature is not.
    Claim(
        "vi",
        "POCR degrades less than flat Scratch under unseen distractors",
        "scratch",
        "pocr/gt-effnet",
        "SAM-LIV 79.3 → 76.0 vs LIV 49.4 → 27.0",
        novel=True,
    ),
    Claim(
        "vi",
        "POCR (segmenter masks) degrades less than flat Scratch under unseen distractors",
        "scratch",
        "pocr/felzenszwalb-effnet",
        "SAM-LIV 79.3 → 76.0 vs LIV 49.4 → 27.0",
        novel=True,
    ),
    # Table II: the object-centric baseline, its "what" trained from scratch on GT crops.
    Claim(
        "VIMA",
        "POCR beats VIMA on GT masks (POCR with GT masks)",
        "pocr/gt-effnet",
        "vima/gt",
        "SAM-LIV 79.3 vs VIMA 31.0 (pick_up_cup), 35.3 vs 5.7 (put_rubbish_in_bin)",
    ),
    Claim(
        "VIMA",
        "POCR beats VIMA on GT masks (POCR with segmenter masks, the paper's pairing)",
        "pocr/felzenszwalb-effnet",
        "vima/gt",
        "SAM-LIV 79.3 vs VIMA 31.0 (pick_up_cup), 35.3 vs 5.7 (put_rubbish_in_bin)",
    ),
    # The appendix's BC-RNN table: (i) again with robomimic's recurrent policy on every side.
    Claim(
        "i-rnn",
        'POCR beats its flat counterpart with the same "what" under BC-RNN (GT masks)',
        "pocr/gt-effnet/rnn",
        "effnet/rnn",
        "BC-RNN: SAM-LIV 78.7 vs LIV 52.5, R3M 56.0, ImageNet 14.5 (pick_up_cup)",
    ),
    Claim(
        "i-rnn",
        'POCR beats its flat counterpart with the same "what" under BC-RNN (segmenter masks)',
        "pocr/felzenszwalb-effnet/rnn",
        "effnet/rnn",
        "BC-RNN: SAM-LIV 78.7 vs LIV 52.5, R3M 56.0, ImageNet 14.5 (pick_up_cup)",
    ),
)

# The appendix's demo-count figure: POCR keeps improving with more demos, the baselines plateau.
APPENDIX_DEMOS = (
    "SAM-LIV keeps improving from 10 to 100 demos; LIV grows more slowly, R3M, ImageNet and "
    "Scratch plateau (appendix figure, pick_up_cup and put_rubbish_in_bin)"
)
CLAIMS += tuple(
    Claim(
        "demos",
        f"POCR gains more than {label} from 10 demos to the study's 100",
        better,
        worse,
        paper,
        gain_from=10,
    )
    for better, worse, label, paper in (
        ("pocr/felzenszwalb-effnet", "effnet", "flat", APPENDIX_DEMOS),
        ("pocr/felzenszwalb-effnet", "scratch", "flat Scratch", APPENDIX_DEMOS),
        ("pocr/gt-effnet", "effnet", "flat (POCR with GT masks)", APPENDIX_DEMOS),
        ("pocr/gt-effnet", "scratch", "flat Scratch (POCR with GT masks)", APPENDIX_DEMOS),
        # Not in the paper's figure, whose baselines are flat: VIMA reads GT masks, so POCR does too.
        (
            "pocr/gt-effnet",
            "vima/gt",
            "VIMA (both on GT masks)",
            "not in the paper's figure (its baselines are LIV, R3M, ImageNet and Scratch)",
        ),
    )
)

# Not the paper's: which part of VIMA-GT makes its difference from POCR here (the `vima-ablation`
# preset); the whole difference is the (VIMA) claim. Each names the part as its higher side; it
# "holds" when that part adds success.
VIMA_PARTS = tuple(
    Claim("VIMA part", text, better, worse, "not in the paper: the ablation of VIMA-GT against POCR here")
    for better, worse, text in (
        (
            "vima/gt",
            "vima/gt-effnet",
            "VIMA's trained crop CNN over the frozen embedding, in VIMA's transformer",
        ),
        (
            "pocr/gt-crops",
            "pocr/gt-effnet",
            "VIMA's trained crop CNN over the frozen embedding, in POCR's slot MLP",
        ),
        (
            "vima/gt-effnet",
            "pocr/gt-effnet",
            "VIMA's tokens and transformer over POCR's MLP, on the same frozen slots",
        ),
        (
            "pocr/gt-effnet/attention",
            "pocr/gt-effnet",
            "Self-attention over the slots (the paper's eq. 1) over the MLP",
        ),
    )
)

# A gap is "small" when its whole 95 % interval lies within this many points of zero: three
# times the paper's 3.4, about what its 3 seeds' standard errors (0.7 to 3.3) allow.
SMALL_GAP = 0.10


def main_demos(rows: list[ResultRow]) -> int | None:
    """The demo count most finished rows were trained on (the larger on a tie): the tables' and
    the claims' count, the demo-count ablation's other counts aside."""
    counts = Counter(r.get("demos") for r in rows if r.get("status") == "done")
    return max(counts, key=lambda n: (counts[n], n or 0)) if counts else None


def rollouts_by_seed(
    rows: list[ResultRow], task: str, method: str, key: str = "final_rollouts", demos: int | None = None
) -> dict[int, list[int]]:
    """Seed -> the outcomes of ``method``'s finished runs on ``task`` at ``demos`` demos (by
    default the rows' main count: a demo-count ablation's runs of the same seed are not these)."""
    demos = main_demos(rows) if demos is None else demos
    return {
        r["seed"]: r[key]
        for r in rows
        if r["task"] == task
        and r["method"] == method
        and r.get("status") == "done"
        and r.get("demos") == demos
        and r.get(key)
    }


def _gains(rows, task, method, fewer: int) -> dict[int, list[int]]:
    """Per seed and rollout: the outcome at the main demo count − the outcome at ``fewer`` demos
    (the same evaluation seeds)."""
    many, few = rollouts_by_seed(rows, task, method), rollouts_by_seed(rows, task, method, demos=fewer)
    return {s: [a - b for a, b in zip(many[s], few[s])] for s in many if s in few}


def _drops(rows, task, method) -> dict[int, list[int]]:
    """Per seed and rollout: in-distribution outcome − novel-distractor outcome (same rollout seeds)."""
    ins, novel = (
        rollouts_by_seed(rows, task, method),
        rollouts_by_seed(rows, task, method, "novel_final_rollouts"),
    )
    return {s: [a - b for a, b in zip(ins[s], novel[s])] for s in ins if s in novel}


# A drop is bounded by the success it drops from: a side below this in distribution cannot show
# that it degrades more, so a claim about its drop is untestable rather than inconclusive.
DROP_FLOOR = 0.10


@dataclass(frozen=True)
class Verdict:
    claim: Claim
    task: str
    better: Estimate
    worse: Estimate
    difference: Estimate
    # For a drop claim: the in-distribution success of the side said to drop more.
    headroom: Estimate | None = None

    @property
    def verdict(self) -> str:
        """From the interval that resamples the seeds and the rollouts."""
        return self._verdict(self.difference.low, self.difference.high)

    @property
    def rollouts_only_verdict(self) -> str:
        """From the interval with the seeds held fixed (what the tables gave before)."""
        return self._verdict(self.difference.rollouts_low, self.difference.rollouts_high)

    def _verdict(self, low: float, high: float) -> str:
        if self.headroom is not None and self.headroom.mean < DROP_FLOOR:
            return "untestable"
        return direction(low, high, self.difference.seed_means)

    @property
    def size_verdict(self) -> str | None:
        return size(self.claim, self.difference)


def direction(low: float, high: float, seed_means: tuple[float, ...] = ()) -> str:
    """'holds' when the interval lies above 0 (and every seed's difference is positive),
    'does not hold' when below (every seed's negative), 'inconclusive' otherwise."""
    if low > 0 and all(m > 0 for m in seed_means):
        return "holds"
    if high < 0 and all(m < 0 for m in seed_means):
        return "does not hold"
    return "inconclusive"


def size(claim: Claim, difference: Estimate | None) -> str | None:
    """For a claim of a small gap: 'small' when the whole interval lies within SMALL_GAP of 0,
    'not small' when it lies wholly beyond, 'inconclusive' otherwise; None for other claims."""
    if claim.paper_gap is None or difference is None:
        return None
    if -SMALL_GAP <= difference.low and difference.high <= SMALL_GAP:
        return "small"
    if difference.low > SMALL_GAP or difference.high < -SMALL_GAP:
        return "not small"
    return "inconclusive"


def _sides(rows: list[ResultRow], claim: Claim, task: str) -> tuple[dict, dict]:
    """Each side's outcomes per training seed on ``task``: success, for a drop claim the drop, for
    a gain claim the gain."""
    if claim.novel:
        return _drops(rows, task, claim.better), _drops(rows, task, claim.worse)
    if claim.gain_from is not None:
        return _gains(rows, task, claim.better, claim.gain_from), _gains(
            rows, task, claim.worse, claim.gain_from
        )
    return rollouts_by_seed(rows, task, claim.better), rollouts_by_seed(rows, task, claim.worse)


def verdicts(rows: list[ResultRow], claims: tuple[Claim, ...] = CLAIMS) -> list[Verdict]:
    """Every claim on every task where both sides have rows."""
    out = []
    for claim in claims:
        for task in sorted({r["task"] for r in rows}):
            better, worse = _sides(rows, claim, task)
            if not better or not worse:
                continue
            difference = paired_difference(better, worse)
            if difference is None:
                continue
            headroom = (
                estimate(list(rollouts_by_seed(rows, task, claim.better).values())) if claim.novel else None
            )
            out.append(
                Verdict(
                    claim,
                    task,
                    estimate(list(better.values())),
                    estimate(list(worse.values())),
                    difference,
                    headroom,
                )
            )
    return out


@dataclass(frozen=True)
class PooledVerdict:
    """One claim over every task where it is testable: the mean over tasks of the difference,
    its interval with each task's seeds and rollouts resampled
    (:func:`~pocr_bench.bench.stats.pooled_difference`), rliable's aggregates, and the per-task
    verdicts beside it."""

    claim: Claim
    per_task: tuple[Verdict, ...]
    difference: Estimate | None  # None when no task is testable
    aggregates: Aggregates | None = None

    @property
    def pooled_tasks(self) -> tuple[str, ...]:
        return tuple(v.task for v in self.per_task if v.verdict != "untestable")

    @property
    def verdict(self) -> str:
        if self.difference is None:
            return "untestable"
        return direction(self.difference.low, self.difference.high)

    @property
    def rollouts_only_verdict(self) -> str:
        if self.difference is None:
            return "untestable"
        return direction(self.difference.rollouts_low, self.difference.rollouts_high)

    @property
    def size_verdict(self) -> str | None:
        return size(self.claim, self.difference)

    @property
    def disagreeing(self) -> tuple[Verdict, ...]:
        """The testable tasks whose own verdict differs from the pooled one."""
        return tuple(v for v in self.per_task if v.verdict not in ("untestable", self.verdict))


def pooled_verdicts(
    rows: list[ResultRow], per_task: list[Verdict] | None = None, claims: tuple[Claim, ...] = CLAIMS
) -> list[PooledVerdict]:
    """Every claim with rows on at least one task, pooled over its testable tasks."""
    per_task = verdicts(rows, claims) if per_task is None else per_task
    out = []
    for claim in claims:
        mine = tuple(v for v in per_task if v.claim == claim)
        if not mine:
            continue
        testable = {v.task: _sides(rows, claim, v.task) for v in mine if v.verdict != "untestable"}
        out.append(
            PooledVerdict(
                claim,
                mine,
                pooled_difference(testable) if testable else None,
                aggregates(testable) if testable and not claim.novel and claim.gain_from is None else None,
            )
        )
    return out


def _why(v: Verdict) -> str:
    if v.verdict != "untestable":
        return ""
    return f" (`{v.claim.better}` at {100 * v.headroom.mean:.0f} % in distribution)"


def _pooled_section(rows: list[ResultRow], per_task: list[Verdict]) -> list[str]:
    """The pooled verdicts, where each per-task verdict disagrees, and (vi) over its flat sides."""
    pooled = pooled_verdicts(rows, per_task)
    if not pooled:
        return []
    if all(len(p.per_task) < 2 for p in pooled):
        return _vi_summary(pooled)  # one task: the per-task table says the rest
    lines = [
        "",
        "## Pooled over tasks",
        "",
        "The mean over tasks of the difference (each task weighs the same; a drop claim pools the tasks where it "
        "is testable), ± the standard error over the tasks' differences, with its 95 % interval, each task's "
        "training seeds and rollouts resampled. **holds** when "
        "the interval lies above 0, **does not hold** when below, **inconclusive** otherwise. Beside it, "
        "rliable's interquartile mean of each side and the probability that the higher side beats the lower "
        "on a task (over the seeds both sides have on every pooled task, with rliable's interval over the "
        "seeds); the last column names the tasks whose own verdict differs.",
        "",
        "| claim | the paper's higher side | lower side | tasks pooled | mean difference (higher − lower) "
        "| verdict | IQM and P(improvement) | per-task verdicts | disagreeing tasks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in pooled:
        counts = {}
        for v in p.per_task:
            counts[v.verdict] = counts.get(v.verdict, 0) + 1
        tally = ", ".join(f"{n} {kind}" for kind, n in counts.items())
        disagreeing = ", ".join(f"`{v.task}` ({v.verdict})" for v in p.disagreeing) or "none"
        lines.append(
            f"| ({p.claim.key}) {p.claim.text} | `{p.claim.better}` | `{p.claim.worse}` | "
            f"{len(p.pooled_tasks)} of {len(p.per_task)} | "
            f"{p.difference.percent() if p.difference else '—'} | **{p.verdict}**{_size_note(p)} | "
            f"{p.aggregates.text() if p.aggregates else '—'} | {tally} | {disagreeing} |"
        )
    return lines + _vi_summary(pooled) + _changed_section(pooled)


def _size_note(verdict) -> str:
    """For a claim of a small gap: the size verdict beside the paper's gap."""
    if verdict.size_verdict is None:
        return ""
    return (
        f"; size: **{verdict.size_verdict}** (within ±{100 * SMALL_GAP:.0f} points; "
        f"the paper's gap: {100 * verdict.claim.paper_gap:.1f})"
    )


def _changed_section(pooled: list[PooledVerdict]) -> list[str]:
    """Every verdict that the seeds' resampling changes, against the interval of the rollouts alone."""
    changed = [
        (f"pooled over {len(p.pooled_tasks)} tasks", p)
        for p in pooled
        if p.verdict != p.rollouts_only_verdict
    ] + [(f"`{v.task}`", v) for p in pooled for v in p.per_task if v.verdict != v.rollouts_only_verdict]
    lines = [
        "",
        "## Verdicts the seeds' resampling changes",
        "",
        "Each verdict that differs from the one the interval with the seeds held fixed (the rollouts "
        "resampled alone) would give. That interval is the one used before the seeds were resampled: it "
        "drew each seed's rollouts on their own, as if every seed had seen other scenes. The new one draws "
        "the scenes once for every seed and both sides, as they were evaluated, so where the sides fail on "
        "the same scenes it can be the narrower: a verdict can change to **holds** as well as to "
        "**inconclusive**.",
        "",
    ]
    if not changed:
        return lines + ["None: every verdict is the same under both intervals."]
    for where, v in changed:
        d = v.difference
        lines.append(
            f"- ({v.claim.key}) {v.claim.text}, {where}: **{v.rollouts_only_verdict}** → **{v.verdict}** "
            f"(rollouts alone [{100 * d.rollouts_low:.1f}, {100 * d.rollouts_high:.1f}]; "
            f"seeds too [{100 * d.low:.1f}, {100 * d.high:.1f}])"
        )
    return lines


def _vi_summary(pooled: list[PooledVerdict]) -> list[str]:
    """(vi) over all its flat sides: untestable only when every one of them is on the floor."""
    drops = [p for p in pooled if p.claim.novel]
    if not drops:
        return []
    testable = [p for p in drops if p.verdict != "untestable"]
    flat = sorted({p.claim.better for p in drops})
    summary = (
        "untestable: every flat side (" + ", ".join(f"`{m}`" for m in flat) + ") succeeds in under "
        f"{100 * DROP_FLOOR:.0f} % of in-distribution rollouts on every task"
        if not testable
        else "; ".join(f"**{p.verdict}** against `{p.claim.better}` for `{p.claim.worse}`" for p in testable)
    )
    return ["", f"(vi) over its flat sides: {summary}."]


def differing_settings(rows: list[ResultRow], base: list[dict]) -> dict[str, tuple]:
    """The configuration leaves in which ``rows`` differ from ``base``: key -> (theirs, base's)."""

    def leaves(tree, prefix=""):
        out = {}
        for key, value in tree.items():
            if isinstance(value, dict):
                out |= leaves(value, f"{prefix}{key}.")
            else:
                out[f"{prefix}{key}"] = value
        return out

    mine, theirs = leaves(rows[0].get("config", {})), leaves(base[0].get("config", {}))
    # A key one side lacks is a setting added after its rows were recorded (or left out at its
    # default, as such a setting is): it ran at the default.
    defaults = leaves(json.loads(json.dumps(RunConfig().to_dict())))
    sides = {
        key: (mine.get(key, defaults.get(key)), theirs.get(key, defaults.get(key))) for key in mine | theirs
    }
    return {key: sides[key] for key in sorted(sides) if sides[key][0] != sides[key][1]}


def setting_label(rows: list[ResultRow], base: list[dict]) -> str:
    """What sets ``rows`` apart from ``base``, e.g. 'what.pca_dims = 16 (4 in this run)'."""
    differs = differing_settings(rows, base)
    return ", ".join(f"{key} = {ours} ({other} in this run)" for key, (ours, other) in differs.items()) or (
        "the same configuration"
    )


def _mixes_settings(claim: Claim, variant_methods: set[str], settings: dict) -> bool:
    """Whether re-testing ``claim`` with the variant's rows would set one side under the other
    setting against a side the setting also changes, left at this run's: not like for like."""
    return any(
        side not in variant_methods and not all(_leaves_as_it_is(setting, side) for setting in settings)
        for side in (claim.better, claim.worse)
    )


def _leaves_as_it_is(setting: str, method_name: str) -> bool:
    """Whether a setting leaves a method's runs as they are: the frozen embedding's (``what.*``)
    a method without one, a from-scratch CNN's (``CNN_SETTINGS``) a policy that does not name it
    among those it reads (one that names none, a plugin's say, may read any)."""
    method = get_method(method_name)
    if setting.startswith("what."):
        return method.frozen_dim == 0
    if setting in CNN_SETTINGS:
        return setting not in POLICIES.get(method.policy).info.get("reads", CNN_SETTINGS)
    return False


def _sensitivity_section(rows: list[ResultRow], variants: dict[str, list[dict]]) -> list[str]:
    """Each claim that a variant's methods take part in, tested again with the variant's rows in
    place of this run's rows of those methods, beside this run's own verdict on the same tasks
    and seeds (a variant run on fewer of them is compared on those alone)."""
    lines = [
        "",
        "## Sensitivity to settings",
        "",
        "The claims again with some methods' rows from runs under another setting in place of this run's rows "
        "of those methods, like for like: a claim is tested again only when each of its sides is either in the "
        "other setting's runs or unchanged by that setting (a setting of the frozen embedding leaves a method "
        "without one as it is). Each pair of lines compares the two settings on the same tasks and training "
        "seeds: those the other setting's runs have.",
        "",
        "| claim | setting (tasks × seeds) | per-task differences and verdicts | pooled difference | pooled verdict |",
        "|---|---|---|---|---|",
    ]
    for label, variant in variants.items():
        covered = {(r["task"], r["seed"]) for r in variant}
        methods = {r["method"] for r in variant}
        # A method the variant changes is taken from the variant alone: where its run there is
        # missing (a partial sweep), it is left out of both lines, not kept at this run's setting.
        runs = {(r["task"], r["method"], r["seed"]) for r in variant}
        base = [
            r
            for r in rows
            if (r["task"], r["seed"]) in covered
            and (r["method"] not in methods or (r["task"], r["method"], r["seed"]) in runs)
        ]
        merged = [r for r in base if r["method"] not in methods] + variant
        settings = differing_settings(variant, rows)
        tasks, seeds = len({t for t, _ in covered}), len({s for _, s in covered})
        # A partial sweep covers some tasks on fewer seeds: say how many of the cells it has.
        extent = (
            f"{tasks} × {seeds}" if len(covered) == tasks * seeds else f"{len(covered)} of {tasks} × {seeds}"
        )
        before = {p.claim: p for p in pooled_verdicts(base)}
        for after in pooled_verdicts(merged):
            if not {after.claim.better, after.claim.worse} & methods:
                continue
            if _mixes_settings(after.claim, methods, settings):
                continue
            for name, p in (
                (f"this run's ({extent})", before.get(after.claim)),
                (f"{label} ({extent})", after),
            ):
                if p is None:
                    continue
                per_task = "; ".join(
                    f"`{v.task}` {v.difference.percent()} **{v.verdict}**" for v in p.per_task
                )
                lines.append(
                    f"| ({p.claim.key}) {p.claim.text}: `{p.claim.better}` − `{p.claim.worse}` | {name} | "
                    f"{per_task} | {p.difference.percent() if p.difference else '—'} | **{p.verdict}** |"
                )
    return lines


def claims_markdown(
    rows: list[ResultRow],
    binding: list[dict] | None = None,
    sensitivity: dict[str, list[ResultRow]] | None = None,
    explained: list[dict] | None = None,
) -> str:
    """The claims table; ``binding``: segcheck reports (:func:`pocr_bench.bench.segcheck.run_segcheck`)
    for claim (vii); ``sensitivity``: rows of runs under another setting, by its label;
    ``explained``: ``pocr-bench explain``'s explanations, a sentence per segmenter row for (iv)."""
    lines = [
        "# The paper's claims, tested",
        "",
        "Final success (%) of each side, mean ± s.e. over training seeds [95 % interval]; the difference is "
        "the higher",
        "side's mean minus the lower side's. The intervals are two-level bootstraps: the training seeds "
        "resampled within",
        "the task (rliable's stratified bootstrap, the two sides independently), then the rollouts within "
        "each drawn seed",
        "(the same evaluation scenes for both sides). Verdict: **holds** when the difference's interval lies "
        "above 0 and",
        "every training seed's difference is positive, **does not hold** when it lies below 0 and every "
        "seed's is negative,",
        "**inconclusive** otherwise (a bound printed 0.0 beside **holds** lies above 0 by less than 0.05 "
        "points: the percentile falls between resamples). For (vi) each side is the drop from",
        "in-distribution to unseen distractors, so the claim holds when flat drops more than POCR; it is",
        f"**untestable** when flat succeeds in under {100 * DROP_FLOOR:.0f} % of in-distribution rollouts, "
        "too few to drop from. For (demos) each side is the gain from the fewer demos to the main count, "
        "rollout by rollout.",
    ]
    per_task = verdicts(rows)
    lines += _pooled_section(rows, per_task)
    lines += [
        "",
        "## Per task",
        "",
        "| claim | task | the paper's higher side | its success | "
        "the paper's lower side | its success | difference (higher − lower) | verdict | the paper's figures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v in per_task:
        lines.append(
            f"| ({v.claim.key}) {v.claim.text} | `{v.task}` | `{v.claim.better}` | "
            f"{v.better.percent()} | `{v.claim.worse}` | "
            f"{v.worse.percent()} | {v.difference.percent()} | **{v.verdict}**{_why(v)}{_size_note(v)} | "
            f"{v.claim.paper} |"
        )
    lines += _vima_parts_section(rows)
    if explained:
        lines += _explained_section(explained)
    if sensitivity:
        lines += _sensitivity_section(rows, sensitivity)
    if binding:
        lines += _binding_section(binding)
    return "\n".join(lines) + "\n"


def _vima_parts_section(rows: list[ResultRow]) -> list[str]:
    """Each part of VIMA-GT against the row without it, pooled over the tasks both have and per task."""
    pooled = pooled_verdicts(rows, claims=VIMA_PARTS)
    if not pooled:
        return []  # the ablation's own rows are not in
    lines = [
        "",
        "## VIMA-GT against POCR, part by part",
        "",
        "Not the paper's claims: each row sets a part of VIMA-GT (its higher side) against the row "
        "without it, with the same statistics as above; a part **holds** when it adds success. The "
        "whole difference is claim (VIMA), POCR against VIMA-GT.",
        "",
        "| part | with it | without it | tasks | mean difference | verdict | per task |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in pooled:
        per_task = ", ".join(f"`{v.task}` {v.difference.percent()} ({v.verdict})" for v in p.per_task)
        lines.append(
            f"| {p.claim.text} | `{p.claim.better}` | `{p.claim.worse}` | {len(p.pooled_tasks)} | "
            f"{p.difference.percent() if p.difference else '—'} | **{p.verdict}** | {per_task} |"
        )
    return lines


def _binding_section(binding: list[dict]) -> list[str]:
    """Claim (vii): the segmenter checks' binding accuracy beside the paper's 94.4 %, and for (v)
    the objects each check's masks miss, screened and not."""
    lines = [
        "",
        "## (vii) Binding accuracy near the paper's 94.4 %",
        "",
        "`pocr-bench segcheck` on the run's own demo files (the paper's procedure: "
        "objects matched to slots by IoU on each",
        "demo's first frame, then checked in every frame). The paper: "
        "94.4 % overall with SAM, 76.5–99.4 % per task. The last column: the objects in no slot in the "
        "most of the frames that show them.",
        "",
        "| task | where | screening | frames | binding accuracy | FG-ARI | missed most |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in binding:
        lines.append(
            f"| `{b['task']}` | {b['where']} | {'on' if b['screening'] else 'off'} | {b['frames']} | "
            f"{100 * b['binding_accuracy']:.1f} % | {b['fg_ari_mean']:.3f} | {most_missed(b)} |"
        )
    # The overall figure is the pipeline's as the paper runs it: screened where the segmenter's
    # methods screen by default.
    weightfree = [
        b for b in binding if not reads_ground_truth(b["where"]) and b["screening"] == screens(b["where"])
    ]
    if weightfree:
        frames = sum(b["frames"] for b in weightfree)
        overall = sum(b["binding_accuracy"] * b["frames"] for b in weightfree) / frames
        verdict = (
            "near (within 5 points)"
            if abs(overall - 0.944) <= 0.05
            else ("below" if overall < 0.944 else "above")
        )
        lines += [
            "",
            f"Weight-free segmenter, all tasks above: **{100 * overall:.1f} %** over {frames} frames, "
            f"{verdict} the paper's 94.4 %.",
        ]
    return lines


def _explained_section(explained: list[dict]) -> list[str]:
    """Claim (iv), caused rather than correlated: what would have fixed each segmenter row's failures."""
    segmenter_rows = [run for run in explained if not get_method(run["method"]).reads_ground_truth]
    if not segmenter_rows:
        return []
    lines = [
        "",
        "## (iv) What would have fixed the segmenter rows' failures",
        "",
        "`pocr-bench explain` replayed each failed rollout of these runs with one part swapped for its",
        "oracle (`explain.md` beside this file has every cell; each interval spans a Wilson interval",
        "over the failures and a bootstrap that resamples the training seeds, then their failures):",
        "",
    ]
    for entry in cell_table(segmenter_rows):
        seeds = len(
            {
                run["seed"]
                for run in segmenter_rows
                if (run["task"], run["method"]) == (entry["task"], entry["method"])
            }
        )
        lines.append(f"- {sentence(entry, seeds)}")
    return lines
