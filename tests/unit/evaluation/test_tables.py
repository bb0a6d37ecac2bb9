"""Paper table layout and reference numbers (README "Open-loop evaluation")."""

from __future__ import annotations

import csv
import math

import pytest

from dipp_til.evaluation import tables


def test_paper_rows_match_spec():
    assert len(tables.PAPER_ROWS) == 15
    til = tables.find_row("NN&CF", "NN&CF / TIL")
    assert til.options == {"structure": "nn_cf", "update": "nn_cf", "method": "til", "cost_weights": "equal"}
    assert dict(zip(tables.COLUMN_KEYS, til.paper))["collision"] == 3.58
    human = tables.find_row("NN&CF", "CF / Human")
    assert human.options["update"] == "none" and human.options["cost_weights"] == "human"
    assert math.isnan(dict(zip(tables.COLUMN_KEYS, human.paper))["prediction_ade"])
    assert len({r.key for r in tables.PAPER_ROWS}) == 15  # option combinations are distinct
    for structure, label in tables.DEMO_ROW_LABELS:
        tables.find_row(structure, label)
    with pytest.raises(ValueError, match="valid"):
        tables.find_row("NN", "nope")


def test_write_table_puts_paper_next_to_ours(tmp_path):
    row = {
        "structure": "NN",
        "label": "NN / TIL",
        "plan_error_1s": 0.25,
        "plan_error_3s": 0.9,
        "style_error_in": 0.01234,
        "red_light": 1.5,
        "off_route": 0.0,
        "collision": 2.0,
        "prediction_ade": 0.7,
        "prediction_fde": 1.8,
        "style_error_out": 0.04,
        "n": 3,
    }
    other = dict(row, structure="NN", label="custom", collision=float("nan"))
    md, csv_path = tables.write_table([row, other], tmp_path / "t")
    text = md.read_text().splitlines()
    ours = next(i for i, line in enumerate(text) if "NN / TIL" in line)
    assert "| ours | 0.2500 | 0.9000 | 0.01234 | 1.50 |" in text[ours]
    assert text[ours + 1].startswith("|  |  | paper | 0.2038 | 0.5076 | 0.03950 | 0.19 |")
    custom = next(line for line in text if "custom" in line)
    assert "–" in custom
    rows = list(csv.DictReader(csv_path.open()))
    assert float(rows[0]["paper_collision"]) == 2.87 and rows[1]["paper_collision"] == ""
    assert rows[0]["n"] == "3"


def test_dipp_table_layout(tmp_path):
    from dipp_til.evaluation.dipp_metrics import DIPP_METRIC_KEYS

    assert tuple(k for k, _ in tables.DIPP_COLUMNS) == DIPP_METRIC_KEYS
    row = {k: 0.5 for k in DIPP_METRIC_KEYS} | {"label": "NN", "frames": 4, "collision": 25.0}
    row["prediction_fde_dipp"] = float("nan")
    md, csv_path = tables.write_dipp_table([row], tmp_path / "d")
    text = md.read_text()
    assert "| model | frames | Collision % | Red light % | Off route % | Acc (m/s²) |" in text
    assert "| NN | 4 | 25.00 | 0.50 | 0.50 | 0.5000 |" in text and text.count("–") >= 1
    (back,) = list(csv.DictReader(csv_path.open()))
    assert list(back)[:3] == ["label", "frames", "collision"] and float(back["collision"]) == 25.0
