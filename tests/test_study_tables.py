"""The README's study tables are copied from the generated report (docs/study/report.csv): every figure
they show must be the report's, rounded as shown, so that a regenerated study cannot leave them behind."""

import csv
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
REPORT = ROOT / "docs" / "study" / "report.csv"

#: the README heading a table sits under -> for each of its columns, the report's field and the scale shown
TABLES = {
    "## The study": {
        "SR %": ("success", 100),
        "ΔSR (paired)": ("delta_success", 100),
        "unsafe %": ("unsafe", 100),
        "path length m": ("path_length_m", 1),
        "model MB": ("model_mb", 1),
    },
    "### Fidelity to dense": {
        "model MB": ("model_mb", 1),
        "agrees with dense %": ("agree", 100),
        "KL mnat": ("kl_nats", 1000),
        "walked-path deviation m": ("dtw_deviation_m", 1),
        "SR %": ("success", 100),
    },
}


def _table(section: str) -> list[dict[str, str]]:
    text = (ROOT / "README.md").read_text()
    body = text[text.index(section + "\n") + len(section) :]
    body = body[: body.find("\n#")]  # up to the next heading
    lines = [line for line in body.splitlines() if line.startswith("|")]
    start = next(i for i, line in enumerate(lines) if line.startswith("| variant"))
    rows = []
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    for line in lines[start + 2 :]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) != len(header):
            break
        rows.append(dict(zip(header, cells, strict=True)))
    return rows


def _shown(value: str) -> tuple[float, int]:
    """The leading number of a cell and its decimals (a cell may add an interval after it)."""
    number = re.match(r"-?\d+(\.\d+)?", value).group()
    return float(number), len(number.partition(".")[2])


@pytest.mark.parametrize("section", TABLES)
def test_the_readme_shows_the_generated_reports_figures(section):
    report = {row["variant"]: row for row in csv.DictReader(REPORT.open())}
    rows = _table(section)
    assert rows, f"README.md: no table under {section}"
    for row in rows:
        assert row["variant"] in report, f"README.md {section}: {row['variant']} is not in {REPORT.name}"
        for column, (field, scale) in TABLES[section].items():
            if not row[column]:  # dense's own delta is left empty
                continue
            value, decimals = _shown(row[column])
            expected = round(float(report[row["variant"]][field]) * scale, decimals)
            assert value == pytest.approx(expected, abs=1e-9), (section, row["variant"], column)
