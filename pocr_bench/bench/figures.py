"""The study as figures: the headline (each method's success per task and pooled, with the
seed-and-rollout intervals of :mod:`pocr_bench.bench.stats`) drawn with rliable's interval plot,
and the claims' pooled differences with their intervals and each task's beside them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import atomic_path
from .claims import PooledVerdict, rollouts_by_seed
from .rows import ResultRow
from .stats import estimate, pooled_estimate


def _pyplot():
    # start-up: matplotlib loads, and takes the Agg backend, only to draw
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".png") as staging:
        fig.savefig(staging, dpi=110, bbox_inches="tight")
    _pyplot().close(fig)


def headline_figure(rows: list[ResultRow], methods: list[str], tasks: list[str], path: Path) -> bool:
    """Success (%) of each trained method on each task and pooled over them; False (nothing
    written) when no method has rows on every task."""
    from rliable import plot_utils  # noqa: PLC0415 (start-up: it loads matplotlib)

    points, intervals, shown = {}, {}, []
    for method in methods:
        cells = {t: list(rollouts_by_seed(rows, t, method).values()) for t in tasks}
        if not all(cells.values()):
            continue
        estimates = [estimate(cells[t]) for t in tasks] + [pooled_estimate(cells)]
        points[method] = 100 * np.array([e.mean for e in estimates])
        intervals[method] = 100 * np.array([[e.low for e in estimates], [e.high for e in estimates]])
        shown.append(method)
    if not shown:
        return False
    fig, _ = plot_utils.plot_interval_estimates(
        points,
        intervals,
        metric_names=[*tasks, f"mean over {len(tasks)} tasks"],
        algorithms=shown,
        xlabel="success (%), 95 % interval over seeds and rollouts",
        subfigure_width=2.6,
        row_height=0.32,
        max_ticks=3,
    )
    _save(fig, path)
    return True


def claims_figure(pooled: list[PooledVerdict], path: Path) -> bool:
    """Each claim's pooled difference (higher − lower side, points) with its 95 % interval, each
    task's difference as a dot; False (nothing written) when no claim is testable."""
    testable = [p for p in pooled if p.difference is not None]
    if not testable:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 0.42 * len(testable) + 1.2))
    colours = {"holds": "tab:green", "does not hold": "tab:red", "inconclusive": "tab:gray"}
    for y, p in enumerate(reversed(testable)):
        d = p.difference
        ax.errorbar(
            100 * d.mean,
            y,
            xerr=[[100 * (d.mean - d.low)], [100 * (d.high - d.mean)]],
            fmt="o",
            color=colours[p.verdict],
            capsize=3,
        )
        tasks = [v for v in p.per_task if v.verdict != "untestable"]
        ax.scatter([100 * v.difference.mean for v in tasks], [y] * len(tasks), s=9, color="black", alpha=0.35)
    ax.axvline(0, color="black", linewidth=0.8)
    ax.set_yticks(range(len(testable)))
    ax.set_yticklabels(
        [f"({p.claim.key}) {p.claim.better} − {p.claim.worse}" for p in reversed(testable)], fontsize=8
    )
    ax.set_xlabel("difference in success (points): pooled, 95 % interval (coloured by verdict); tasks (dots)")
    ax.grid(axis="x", alpha=0.3)
    _save(fig, path)
    return True


def demo_count_figure(curve, path: Path) -> None:
    """Success against the number of demos, a panel per task: the mean over seeds with a band of
    one standard error (the paper's appendix figure). ``curve``: :func:`report.demo_curve`'s frame."""
    plt = _pyplot()
    tasks = list(dict.fromkeys(curve.task))
    colours = {method: f"C{i % 10}" for i, method in enumerate(dict.fromkeys(curve.method))}
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for method, part in curve[curve.task == task].groupby("method", sort=False):
            part = part.sort_values("demos")
            mean, se = 100 * part["mean"], 100 * part.se
            ax.plot(part.demos, mean, marker="o", label=method, color=colours[method])
            ax.fill_between(part.demos, mean - se, mean + se, alpha=0.2, color=colours[method])
        ax.set(title=task, xlabel="demonstrations", ylabel="success (%)", ylim=(-2, 102))
        ax.set_xticks(sorted(set(curve.demos)))
        ax.grid(alpha=0.3)
    # beside the panels, not over them: at few demos every line sits low, at many most sit high
    axes[0][-1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    _save(fig, path)
