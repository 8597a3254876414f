"""A study put together: the sensitivity folders beside it, each checked and labelled by the
setting that sets it apart, and a report of a folder no sweep has run in refused."""

import json

import pytest

from pocr_bench.bench.presets import PRESETS
from pocr_bench.bench.study import run_study, sensitivity_rows
from pocr_bench.errors import UsageError

from ..runs import committed_row


def _folder(root, name, rows):
    (root / name / "rows").mkdir(parents=True)
    for i, row in enumerate(rows):
        (root / name / "rows" / f"{i}.json").write_text(json.dumps(row))
    return str(root / name)


def _with(row, **what):
    config = json.loads(json.dumps(row["config"]))
    config["what"] |= what
    return row | {"config": config}


def test_a_sensitivity_folder_is_labelled_by_the_settings_that_set_it_apart(tmp_path):
    here = [committed_row()]
    there = [_with(committed_row(), pca_dims=16), committed_row(status="skipped")]
    before = here[0]["config"]["what"]["pca_dims"]
    found = sensitivity_rows([_folder(tmp_path, "pca", there)], here)
    assert found == {f"what.pca_dims = 16 ({before} in this run)": there[:1]}  # the skipped row left out
    assert sensitivity_rows([_folder(tmp_path, "same", here)], here) == {"the same configuration": here}


def test_a_sensitivity_folder_that_cannot_be_compared_is_one_line_naming_it(tmp_path):
    here = [committed_row()]
    mixed = _folder(
        tmp_path, "mixed", [_with(committed_row(), pca_dims=16), _with(committed_row(), pca_dims=8)]
    )
    with pytest.raises(UsageError, match="its rows were run under 2 configurations"):
        sensitivity_rows([mixed], here)
    with pytest.raises(UsageError, match="no finished rows to compare"):
        sensitivity_rows([_folder(tmp_path, "empty", [])], here)
    with pytest.raises(UsageError, match="no finished rows to compare"):
        sensitivity_rows([_folder(tmp_path, "fine", here)], [])
    damaged = _folder(tmp_path, "damaged", [committed_row(final_success="lots")])
    with pytest.raises(UsageError, match="has a final_success that is not the share"):
        sensitivity_rows([damaged], here)
    (tmp_path / "damaged" / "rows" / "0.json").write_text('{"status": "do')
    with pytest.raises(UsageError, match=r"--sensitivity: .*0\.json cannot be read"):
        sensitivity_rows([damaged], here)


def test_a_report_of_rows_without_a_manifest_is_refused_before_any_work(tmp_path):
    (tmp_path / "rows").mkdir()
    (tmp_path / "rows" / "a.json").write_text(json.dumps(committed_row()))
    with pytest.raises(UsageError, match="has no manifest.json: no sweep has run in it yet"):
        run_study(PRESETS["smoke"], "test", tmp_path, workers=1, report_only=True)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.json", "rows"]
