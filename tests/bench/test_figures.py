"""The study's figures: drawn only where there is something to show (test_report.py draws both)."""

from pocr_bench.bench.claims import pooled_verdicts
from pocr_bench.bench.figures import claims_figure, headline_figure


def _row(task, method, seed, rollouts):
    return {
        "task": task,
        "method": method,
        "seed": seed,
        "demos": 20,
        "status": "done",
        "final_rollouts": rollouts,
    }


ROWS = [_row("close_box", m, s, [1, 0, 1, 1]) for m in ("effnet", "state") for s in (0, 1)]


def test_no_headline_without_a_method_that_has_rows_on_every_task(tmp_path):
    path = tmp_path / "figures" / "headline.png"
    assert not headline_figure(ROWS, ["effnet"], ["close_box", "pick_up_cup"], path)
    assert not headline_figure(ROWS, ["scratch"], ["close_box"], path)
    assert not path.exists() and not path.parent.exists()


def test_no_claims_figure_without_a_testable_claim(tmp_path):
    path = tmp_path / "claims.png"
    assert not claims_figure([], path)
    untestable = [p for p in pooled_verdicts(ROWS) if p.difference is None]
    assert not claims_figure(untestable, path) and not path.exists()
