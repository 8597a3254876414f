"""The README's findings quote the committed reports: every interval in its "What the study
found" section is in a report that the section links to, and every image it shows is committed."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INTERVAL = re.compile(r"\[(-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\]")


def _findings() -> str:
    text = (ROOT / "README.md").read_text().replace("−", "-")
    return text.split("## What the study found", 1)[1].split("\n## ", 1)[0]


def _linked_reports(section: str) -> str:
    paths = {ROOT / m for m in re.findall(r"\]\((reports/[^)#]+\.md)(?:#[^)]*)?\)", section)}
    assert paths, "the findings link to no report"
    missing = [p for p in paths if not p.exists()]
    assert not missing, f"the findings link to reports that are not committed: {missing}"
    return "".join(p.read_text() for p in sorted(paths)).replace("−", "-")


def test_every_interval_in_the_readme_s_findings_is_in_a_linked_report():
    section = _findings()
    reports = _linked_reports(section)
    quoted = INTERVAL.findall(section)
    assert quoted, "the findings quote no interval"
    absent = [f"[{low}, {high}]" for low, high in quoted if f"[{low}, {high}]" not in reports]
    assert not absent, f"intervals in the README that no linked report has: {absent}"


def test_the_readme_s_figures_are_committed():
    section = _findings()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", section)
    assert images, "the findings show no figure"
    assert all((ROOT / image).exists() for image in images), images
