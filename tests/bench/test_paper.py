"""The paper's published numbers: cells as the tables print them, means only over reported tasks."""

import pytest

from pocr_bench.bench.paper import FAMILIES, RESULTS, TASKS, cell, mean_over_tasks


def test_a_cell_is_the_paper_s_mean_and_standard_error_or_empty_where_it_reports_none():
    assert cell("SAM-LIV", "pick_up_cup") == "79.3 ± 0.7"
    assert cell("BC-RNN LIV", "pick_up_cup") == "52.5 ± 2.4"
    assert cell("SAM-R3M", "close_box") == "" and cell("no such row", "pick_up_cup") == ""


def test_a_mean_over_tasks_needs_every_task_reported():
    assert mean_over_tasks("SAM-R3M", ("pick_up_cup", "put_rubbish_in_bin")) == pytest.approx(
        (78.0 + 33.3) / 2
    )
    assert mean_over_tasks("SAM-R3M") is None and mean_over_tasks("SAM-LIV", ()) is None
    assert mean_over_tasks("LIV") == pytest.approx(sum(RESULTS["LIV"][t][0] for t in TASKS) / 7)


def test_the_families_split_the_seven_tasks_and_every_row_names_only_them():
    assert sorted(t for tasks in FAMILIES.values() for t in tasks) == sorted(TASKS)
    assert all(set(row) <= set(TASKS) for row in RESULTS.values())
