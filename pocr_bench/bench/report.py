"""Comparison tables and plots from result rows: CSV, Markdown, LaTeX and a PNG, shaped like the paper's.

- the headline table: methods x tasks, success (%) at the final evaluation (the one with the
  most rollouts), mean ± s.e. over seeds with a 95 % interval that resamples the seeds and
  their rollouts (:mod:`pocr_bench.bench.stats`); as figures too, with the claims';
- the paper's protocol beside it: the maximum each seed reaches during training, mean ± s.e.;
- ablations, found from the methods themselves: every group of methods that differ in exactly
  one attribute gives a table (the "what" encoder: Table I; location: bbox / centroid / none;
  where: SAM vs GT masks; screening on / off; policy: MLP vs self-attention vs BC-RNN);
- in distribution vs unseen distractors for the tasks that have a variant;
- success vs number of demos (PNG) when the run has a demo-count ablation;
- failure attribution counts (segmentation miss, binding error, policy error) for slot methods;
- ``claims.md``: the paper's directional claims with paired differences (:mod:`pocr_bench.bench.claims`).

Where a method reproduces a row of the paper, the paper's number is printed in its own column,
headed "(paper)": it was measured in RLBench with 100 demos and 250k steps, not by this code.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import write_text_atomic
from ..learn.attribution import KINDS
from . import paper
from .claims import claims_markdown, pooled_verdicts, verdicts
from .explain import SHARES, tables_markdown
from .figures import claims_figure, demo_count_figure, headline_figure
from .methods import all_methods, get_method
from .rows import ResultRow
from .stats import estimate, pooled_estimate

ABLATIONS = {
    "what": '"what" encoder',
    "location": "slot location",
    "where": '"where" masks',
    "screening": "foreground screening",
    "policy": "policy",
}


def _mean_se(values) -> str:
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return ""
    if len(values) == 1:  # one seed: no standard error to show
        return f"{100 * values[0]:.1f}"
    return f"{100 * values.mean():.1f} ± {100 * values.std(ddof=1) / np.sqrt(len(values)):.1f}"


def _estimate_cell(rollouts) -> str:
    """Per-seed rollout lists (a column of a group) -> 'mean ± s.e. [low, high]' in %."""
    per_seed = [list(r) for r in rollouts if isinstance(r, list) and r]
    return estimate(per_seed).percent() if per_seed else ""


def results_frame(rows: list[ResultRow]) -> pd.DataFrame:
    records = []
    for r in rows:
        records.append(
            {
                "task": r["task"],
                "method": r["method"],
                "seed": r["seed"],
                "demos": r.get("demos"),
                "status": r["status"],
                "max_success": r.get("max_success"),
                "final_success": r.get("final_success"),
                "novel_max_success": r.get("novel_max_success"),
                "novel_final_success": r.get("novel_final_success"),
                "reason": r.get("reason", ""),
                "final_rollouts": r.get("final_rollouts"),
                "novel_final_rollouts": r.get("novel_final_rollouts"),
                "first_keyframe_error_m": r.get("first_keyframe_error_m"),
                "train_eval_s": (r.get("timings") or {}).get("train_eval_s"),
                "encode_s": (r.get("timings") or {}).get("encode_s"),
                "config_hash": r["config_hash"],
                **{f"failures_{kind}": (r.get("attribution") or {}).get(kind) for kind in KINDS},
            }
        )
    return pd.DataFrame.from_records(records)


def _ordered(names, order: list[str]) -> list[str]:
    """Distinct names in the registry's order (the paper's task order), unknown ones last."""
    names = list(dict.fromkeys(names))
    return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))


def success_table(
    frame: pd.DataFrame, column: str = "max_success", methods=None, with_paper: bool = True
) -> pd.DataFrame:
    """Methods x tasks, mean ± s.e. (of a ``*_rollouts`` column: with its bootstrap CI); skipped
    methods say why; the paper's numbers beside ours."""
    methods = _ordered(frame.method if methods is None else methods, list(all_methods()))
    tasks = _ordered(frame.task, [*paper.TASKS, "pick_up_cup_novel_distractors"])
    done = frame[frame.status == "done"]
    cells = done.groupby(["method", "task"])[column].apply(
        _estimate_cell if column.endswith("_rollouts") else _mean_se
    )
    table = pd.DataFrame(index=pd.Index(methods, name="method"))
    for task in tasks:
        table[task] = [cells.get((m, task), "") for m in methods]
        if with_paper and any(paper.cell(get_method(m).paper_row, task) for m in methods):
            table[f"{task} (paper)"] = [paper.cell(get_method(m).paper_row, task) for m in methods]
    skipped = frame[frame.status == "skipped"].drop_duplicates("method").set_index("method").reason
    for method in methods:
        if method in skipped.index and method not in set(done.method):
            for task in tasks:
                table.loc[method, task] = "skipped — " + skipped[method].split(":")[0]
    for method, task in _failed_cells(frame):
        if method in table.index and task in table.columns and not table.loc[method, task]:
            table.loc[method, task] = "failed"
    return table


def _failed_cells(frame: pd.DataFrame) -> set[tuple[str, str]]:
    """(method, task) of the runs a plugin's part failed in and that have no finished seed."""
    done = set(zip(frame[frame.status == "done"].method, frame[frame.status == "done"].task))
    failed = frame[frame.status == "failed"]
    return set(zip(failed.method, failed.task)) - done


def _with_paper(ours: str, number: float | None) -> str:
    """Our cell with the paper's number after it in parentheses, where the paper has one."""
    if number is None:
        return ours
    return f"{ours} ({number:.1f})" if ours else f"({number:.1f})"


def table_ii(frame: pd.DataFrame) -> pd.DataFrame:
    """The headline in the shape of the paper's Table II: a column per task, in its three
    families, the mean over the tasks, and each task's generalisation variant (unseen
    distractors). A cell is our final success, mean ± s.e. over seeds [95 % CI], with the paper's
    number after it in parentheses where the paper has the row; the mean's interval resamples each
    task on its own (:func:`~pocr_bench.bench.stats.pooled_estimate`)."""
    methods = _ordered(frame.method, list(all_methods()))
    done = frame[frame.status == "done"]
    present = set(done.task)
    tasks = [t for family in paper.FAMILIES.values() for t in family if t in present]
    tasks += sorted(present - set(tasks))  # a task of the user's own, after the paper's
    family_of = {t: name for name, family in paper.FAMILIES.items() for t in family}

    def per_seed(column: str) -> dict:
        return {
            key: [list(r) for r in group[column] if isinstance(r, list) and r]
            for key, group in done.groupby(["method", "task"])
        }

    rollouts, novel = per_seed("final_rollouts"), per_seed("novel_final_rollouts")
    skipped = set(frame[frame.status == "skipped"].method) - set(done.method)
    failed = _failed_cells(frame)
    table = pd.DataFrame(index=pd.Index(methods, name="method"))
    for task in tasks:
        cells = []
        for m in methods:
            ours = _estimate_cell(rollouts.get((m, task), [])) or (
                "skipped" if m in skipped else "failed" if (m, task) in failed else ""
            )
            paper_value = paper.RESULTS.get(get_method(m).paper_row, {}).get(task)
            cells.append(_with_paper(ours, paper_value[0] if paper_value else None))
        label = f"{family_of[task]}: {task}" if task in family_of else task
        table[label] = cells
    if len(tasks) > 1:
        table[f"mean over {len(tasks)} tasks"] = _means(methods, tasks, rollouts)
    for task in tasks:
        if any(novel.get((m, task)) for m in methods):
            table[f"{task}, unseen distractors"] = [_estimate_cell(novel.get((m, task), [])) for m in methods]
    return table


def _means(methods: list[str], tasks: list[str], rollouts: dict) -> list[str]:
    """Each method's mean over the tasks it has rows on (saying so when that is not all of
    them), with the paper's mean over the same tasks."""
    means = []
    for m in methods:
        mine = {t: rollouts[(m, t)] for t in tasks if rollouts.get((m, t))}
        ours = pooled_estimate(mine).percent() if mine else ""
        if mine and len(mine) < len(tasks):
            ours += f" ({len(mine)} of {len(tasks)} tasks)"
        means.append(_with_paper(ours, paper.mean_over_tasks(get_method(m).paper_row, tasks)))
    return means


def not_run_notes(frame: pd.DataFrame) -> list[str]:
    """One line per skipped method (which file is missing and how to get it), and one per run a
    plugin's part failed in (what it raised)."""
    skipped = frame[frame.status == "skipped"].drop_duplicates("method")
    failed = frame[frame.status == "failed"]
    return [f"- `{row.method}`: skipped — {row.reason}" for row in skipped.itertuples()] + [
        f"- `{row.method}` on `{row.task}`, seed {row.seed}: failed — {row.reason}"
        for row in failed.itertuples()
    ]


def markdown(table: pd.DataFrame) -> str:
    if isinstance(table.index, pd.MultiIndex):  # (task, method) rows as two columns
        return table.reset_index().to_markdown(index=False, disable_numparse=True)
    return table.to_markdown(disable_numparse=True)  # keep "40.0" as written, not re-parsed as 40


def _group_name(attribute: str, names: list[str]) -> str:
    """What the methods of an ablation group share, e.g. 'GT masks, bbox, slot_mlp'."""
    method = get_method(names[0])
    shared = {
        "where": f"{method.where} masks",
        "what": f'"what" {method.what}',
        "location": method.location,
        "screening": f"screening {method.screening}",
        "policy": method.policy,
    }
    if not method.kind.has_slots:
        shared = {
            "what": f'{method.representation} "what" {method.what}',
            "representation": method.representation,
            "policy": method.policy,
        }
    return ", ".join(
        v for k, v in shared.items() if k != attribute and not (k == "screening" and method.screening is None)
    )


def ablation_groups(methods: list[str]) -> dict[str, list[list[str]]]:
    """For each attribute, the groups of (at least two) methods that differ in that attribute only."""
    groups: dict[str, list[list[str]]] = {}
    for attribute in ABLATIONS:
        buckets: dict[str, list[str]] = {}
        for name in methods:
            fields = asdict(get_method(name))
            key = json.dumps(
                {k: v for k, v in fields.items() if k not in (attribute, "name", "paper_row")}, sort_keys=True
            )
            buckets.setdefault(key, []).append(name)
        found = [names for names in buckets.values() if len(names) > 1]
        if found:
            groups[attribute] = found
    return groups


def demo_curve(frame: pd.DataFrame) -> pd.DataFrame:
    """Mean and s.e. over seeds of the final success per (task, method, demos), for methods run at
    several demo counts (the final evaluation, as the claims use)."""
    done = frame[frame.status == "done"].dropna(subset=["demos"])
    counts = done.groupby(["task", "method"]).demos.nunique()
    several = counts[counts > 1].index
    done = done.set_index(["task", "method"]).loc[several].reset_index() if len(several) else done.iloc[:0]
    agg = done.groupby(["task", "method", "demos"]).final_success.agg(["mean", "std", "count"]).reset_index()
    agg["se"] = (agg["std"].fillna(0) / np.sqrt(agg["count"])).where(agg["count"] > 1, 0.0)
    return agg


def _seeds_per_cell(frame: pd.DataFrame) -> str:
    """'3 seeds', or for a run still under way '1–2 seeds (a cell without ± has one)'."""
    done = frame[frame.status == "done"]
    counts = done.groupby(["task", "method"]).seed.nunique() if len(done) else pd.Series([0])
    low, high = int(counts.min()), int(counts.max())
    if low == high:
        return f"{high} seed{'s' if high != 1 else ''}"
    return f"{low}–{high} seeds (a cell without ± has one)" if low == 1 else f"{low}–{high} seeds"


def write_reports(
    rows: list[ResultRow],
    directory: str | os.PathLike,
    title: str,
    manifest: dict | None = None,
    binding: list[dict] | None = None,
    sensitivity: dict[str, list[ResultRow]] | None = None,
    explained: list[dict] | None = None,
) -> dict[str, Path]:
    """Every table of the rows into ``directory``; ``binding``: segcheck reports for the claims
    table; ``sensitivity``: rows of the same methods under other settings, by the setting's label
    (the claims are tested again with them, and they are kept in ``sensitivity/``); ``explained``:
    ``pocr-bench explain``'s explanations of some of the rows (a table of what would have fixed
    their failures, and a sentence per segmenter row under claim (iv))."""
    directory = Path(directory)
    frame = results_frame(rows)
    demos = frame.demos.dropna()
    main_demos = demos.mode().iloc[0] if len(demos) else None
    main = frame if main_demos is None else frame[frame.demos.isna() | (frame.demos == main_demos)]
    paths = {
        "csv": directory / "results.csv",
        "markdown": directory / "results.md",
        "latex": directory / "results.tex",
        "rows": directory / "rows.json",
    }
    write_text_atomic(
        paths["csv"], frame.drop(columns=["final_rollouts", "novel_final_rollouts"]).to_csv(index=False)
    )
    text, latex = [f"# {title}"], []
    for section in (
        _headline_section,
        _maximum_section,
        _ablation_sections,
        _novel_sections,
        _bc_rnn_section,
        _failure_section,
    ):
        lines, tables = section(main, main_demos)
        text += lines
        latex += tables
    text += _demo_count_section(frame, directory, paths)
    text += _explained_section(explained)
    text += _claims_section(rows, binding, sensitivity, explained, directory, paths)
    text += _figures_section(main, rows, directory, paths)
    for index, (label, variant) in enumerate((sensitivity or {}).items()):
        paths[f"sensitivity_{index}"] = directory / "sensitivity" / f"{index}.json"
        write_text_atomic(
            paths[f"sensitivity_{index}"],
            json.dumps({"setting": label, "rows": variant}, indent=1, default=float) + "\n",
        )
    if manifest is not None:
        paths["manifest"] = directory / "manifest.json"
        write_text_atomic(paths["manifest"], json.dumps(manifest, indent=2, default=str) + "\n")
    write_text_atomic(paths["markdown"], "\n".join(text) + "\n")
    write_text_atomic(paths["latex"], "\n\n".join(latex))
    write_text_atomic(paths["rows"], json.dumps(rows, indent=1, default=float) + "\n")
    return paths


def _headline_section(main, main_demos) -> tuple[list[str], list[str]]:
    """Table II's shape: the final success of every method on every task, with the paper's."""
    headline = table_ii(main)
    demo_note = f" with {int(main_demos)} demos" if main_demos is not None else ""
    rollouts = sorted({len(r) for r in main.final_rollouts if isinstance(r, list)})
    text = [
        "",
        f"Success (%) at the final evaluation{demo_note} ({'/'.join(map(str, rollouts)) or '?'} rollouts per seed, "
        f"the same evaluation seeds for every method), mean ± s.e. over {_seeds_per_cell(main)} "
        "[95 % interval, the seeds and their rollouts resampled], in the shape of the paper's Table II: "
        "the tasks in its three families "
        "(multi-object with distractors, geometric reasoning, articulated objects), their mean (each task "
        "resampled on its own) and the unseen-distractor evaluation. "
        "`state` is the ceiling: privileged object poses through the same policy head, training and rollouts. "
        "A number in parentheses is the paper's published one for that row and task (RLBench, 100 demos, 250k "
        "steps; its mean over the same tasks), not measured here.",
        "",
        markdown(headline),
    ]
    notes = not_run_notes(main)
    if notes:
        text += [
            "",
            "Skipped for missing checkpoints (`pocr-bench weights list` shows them all):",
            "",
            *notes,
        ]
    return text, [headline.to_latex(escape=True)]


def _maximum_section(main, main_demos) -> tuple[list[str], list[str]]:
    table = success_table(main)
    text = [
        "",
        "## The maximum during training (the paper's protocol)",
        "",
        "The maximum each seed reaches over the evaluations during training, mean ± s.e. over seeds. "
        "Earlier evaluations "
        "may use fewer rollouts than the final one, so this maximum is biased upwards.",
        "",
        markdown(table),
    ]
    return text, [table.to_latex(escape=True)]


def _ablation_sections(main, main_demos) -> tuple[list[str], list[str]]:
    """One table per group of methods that differ in one attribute, where any has a number."""
    text, latex = [], []
    for attribute, groups in ablation_groups(list(dict.fromkeys(main.method))).items():
        for names in groups:
            ablation = success_table(main, "final_rollouts", methods=names)
            if (ablation.drop(columns=[c for c in ablation.columns if c.endswith("(paper)")]) == "").all(
                axis=None
            ):
                continue
            text += [
                "",
                f"## Ablation: {ABLATIONS[attribute]} ({_group_name(attribute, names)})",
                "",
                markdown(ablation),
            ]
            latex.append(ablation.to_latex(escape=True))
    return text, latex


def _novel_sections(main, main_demos) -> tuple[list[str], list[str]]:
    """Each task with an unseen-distractor variant: in distribution beside the variant."""
    text = []
    if not main.novel_max_success.notna().any():
        return text, []
    done = main[(main.status == "done") & main.novel_max_success.notna()]
    for task, part in done.groupby("task"):
        pairs = part.groupby("method", sort=False).agg(
            in_distribution=("final_rollouts", _estimate_cell),
            novel_distractors=("novel_final_rollouts", _estimate_cell),
        )
        text += [
            "",
            f"## {task}: in distribution vs unseen carrot and banana distractors",
            "",
            markdown(pairs),
        ]
    return text, []


def _bc_rnn_section(main, main_demos) -> tuple[list[str], list[str]]:
    """The appendix's BC-RNN table beside ours: each recurrent row with its MLP twin (from this
    sweep's rows), and the paper's numbers for the same pair (its own row, or the nearest one for
    an embedded method)."""
    methods = list(dict.fromkeys(main.method))
    recurrent = [m for m in methods if get_method(m).policy == "rnn"]
    done = main[main.status == "done"]
    if not set(recurrent) & set(done.method):
        return [], []
    # Each recurrent row's MLP twin: the row of its policy ablation group that has the MLP.
    twin = {
        name: other
        for group in ablation_groups(methods).get("policy", [])
        for name in group
        for other in group
        if get_method(other).policy in ("slot_mlp", "flat_mlp")
    }
    cells = done.groupby(["method", "task"]).final_rollouts.apply(_estimate_cell)
    failed, skipped = _failed_cells(main), set(main[main.status == "skipped"].method)
    tasks = _ordered(done[done.method.isin(recurrent)].task, list(paper.TASKS))
    lines = []
    for name in recurrent:
        method = get_method(name)
        paper_row = method.paper_row or paper.BC_RNN_NEAREST.get(method.representation, "")
        for task in tasks:
            ours = cells.get((name, task)) or (
                "skipped" if name in skipped else "failed" if (name, task) in failed else ""
            )
            lines.append(
                {
                    "method": name,
                    "task": task,
                    "ours: MLP": cells.get((twin.get(name), task), ""),
                    "ours: BC-RNN": ours,
                    "the paper's row": paper_row + ("" if method.paper_row else " (nearest)"),
                    "paper: MLP": paper.cell(paper.BC_RNN_ROWS.get(paper_row, ""), task),
                    "paper: BC-RNN": paper.cell(paper_row, task),
                }
            )
    table = pd.DataFrame(lines).set_index("method")
    text = [
        "",
        "## BC-RNN (the appendix's table)",
        "",
        "robomimic's recurrent BC in place of the MLP, on the same inputs: the LSTM is "
        "robomimic's (2 layers of 400); its history is an episode's keyframes, not a window of "
        "control steps, and it trains with every row's optimiser and steps. Each row's MLP twin "
        "is the same representation's feed-forward row of this sweep, where it has one. The "
        "paper's numbers are its BC-RNN table and its Table II (RLBench, SAM masks, LIV or "
        "ImageNet ResNet-50); an embedded method is set beside the paper's row nearest it.",
        "",
        markdown(table),
    ]
    return text, [table.to_latex(escape=True)]


def _failure_section(main, main_demos) -> tuple[list[str], list[str]]:
    """The slot policies' failed rollouts by their first error."""
    attributed = main[(main.status == "done") & main[f"failures_{KINDS[0]}"].notna()]
    if not len(attributed):
        return [], []
    counts = (
        attributed.groupby(["task", "method"], sort=False)[[f"failures_{k}" for k in KINDS]].sum().astype(int)
    )
    counts.columns = [k.replace("_", " ") for k in KINDS]
    text = [
        "",
        "## Why the slot policies failed (final evaluation, all seeds)",
        "",
        "Each failed rollout, classified from ground-truth masks step by step: "
        "a task object in no slot (segmentation "
        "miss), in another object's slot (binding error), "
        "or every task object in its own slot throughout (policy error).",
        "",
        markdown(counts),
    ]
    return text, []


def _demo_count_section(frame, directory: Path, paths: dict) -> list[str]:
    """Success against the number of demos, plotted, where the rows have several counts."""
    curve = demo_curve(frame)
    if not len(curve):
        return []
    done_rows = frame[frame.status == "done"].dropna(subset=["demos"])
    paths["demos_plot"] = directory / "success_vs_demos.png"
    directory.mkdir(parents=True, exist_ok=True)
    demo_count_figure(curve, paths["demos_plot"])
    cells = done_rows.groupby(["task", "method", "demos"]).final_success.apply(_mean_se).reset_index()
    cells = (
        cells.set_index(["task", "method"])
        .loc[curve.set_index(["task", "method"]).index.unique()]
        .reset_index()
    )
    shown = cells.pivot(index=["task", "method"], columns="demos", values="final_success")
    shown.columns = [f"{int(c)} demos" for c in shown.columns]
    return [
        "",
        "## Success vs number of demos",
        "",
        f"![success vs demos]({paths['demos_plot'].name})",
        "",
        markdown(shown),
    ]


def _explained_section(explained: list[dict] | None) -> list[str]:
    """What would have fixed the explained runs' failures, per task and method."""
    if not explained:
        return []
    return [
        "",
        "## What would have fixed the failures (`pocr-bench explain`)",
        "",
        f"The final evaluation's failed rollouts of {len(explained)} run(s), each replayed with one part "
        "swapped for its oracle (GT masks or GT binding from step 0 or from the first error; the "
        f"expert's keyframe at the first error); {SHARES}",
        "",
        tables_markdown(explained).rstrip(),
    ]


def _figures_section(main, rows: list[ResultRow], directory: Path, paths: dict) -> list[str]:
    """The headline and the pooled claims as figures, where the rows span several tasks."""
    tasks = [t for t in paper.TASKS if t in set(main.task)] or sorted(set(main.task))
    if len(tasks) < 2:
        return []
    done = [r for r in rows if r.get("demos") is None or r.get("demos") == _main_demos(main)]
    methods = [m for m in dict.fromkeys(main.method) if (main[main.method == m].status == "done").any()]
    lines = []
    if headline_figure(done, methods, tasks, directory / "headline.png"):
        paths["headline_figure"] = directory / "headline.png"
        lines += ["", "![Success per task and pooled, with 95 % intervals](headline.png)"]
    if claims_figure(pooled_verdicts(done), directory / "claims.png"):
        paths["claims_figure"] = directory / "claims.png"
        lines += ["", "![The claims' differences with 95 % intervals](claims.png)"]
    return lines


def _main_demos(main) -> int | None:
    demos = main.demos.dropna()
    return int(demos.iloc[0]) if len(demos) else None


def _claims_section(rows, binding, sensitivity, explained, directory: Path, paths: dict) -> list[str]:
    """claims.md, where any claim can be tested, and the line linking it."""
    if not (verdicts(rows) or binding):
        return []
    paths["claims"] = directory / "claims.md"
    write_text_atomic(paths["claims"], claims_markdown(rows, binding, sensitivity, explained))
    return [
        "",
        f"The paper's claims, tested with paired differences: [{paths['claims'].name}]({paths['claims'].name}).",
    ]
