"""Per-frame records → summary → table row."""

from __future__ import annotations

import math

import pytest

from dipp_til.evaluation import summary
from dipp_til.evaluation.metrics import METRIC_KEYS


def _rec(domain, user, cls, feats, **metrics):
    r = {"domain": domain, "user": user, "class": cls, "frame_id": "f"}
    r.update({k: math.nan for k in METRIC_KEYS})
    r.update(metrics)
    r.update(dict(zip(summary.FEATURE_KEYS, feats)))
    return r


def test_summary_pools_metrics_and_averages_style_cells():
    expect = {(1, "straight"): [0.1] * 7, (2, "straight"): [0.3] * 7, (1, "turn"): [0.0] * 7}
    records = [
        _rec("in", 1, "straight", [0.2] * 7, plan_error_1s=1.0),
        _rec("in", 1, "straight", [0.0] * 7, plan_error_1s=3.0),  # cell mean 0.1 → error 0
        _rec("in", 1, "turn", [0.5] * 7, plan_error_1s=math.nan),  # invalid value ignored
        _rec("out", 0, "straight", [0.2] * 7, collision=1.0),  # user 0 counts for users 1 and 2
        _rec("out", 0, "straight", [0.2] * 7, collision=0.0),
    ]
    s = summary.summarise(records, expect)
    assert s["in"]["metrics"]["plan_error_1s"] == pytest.approx(2.0)
    assert s["in"]["style_cells"] == pytest.approx({"u1/straight": 0.0, "u1/turn": 0.5})
    assert s["in"]["style_error"] == pytest.approx(0.25)
    assert s["out"]["style_cells"] == pytest.approx({"u1/straight": 0.1, "u2/straight": 0.1})
    assert s["in"]["per_class"]["straight"]["plan_error_1s"] == pytest.approx(2.0)
    assert math.isnan(s["in"]["per_class"]["turn"]["plan_error_1s"])
    row = summary.table_row(s, "NN", "None")
    assert row["collision"] == pytest.approx(50.0)
    assert row["style_error_in"] == pytest.approx(0.25)


def test_average_rows_and_json_safe():
    rows = [
        {"structure": "NN", "label": "x", "collision": 1.0, "x": 2.0},
        {"structure": "NN", "label": "x", "collision": math.nan, "x": 2.0},
        {"structure": "NN", "label": "x", "collision": 3.0, "x": 2.0},
    ]
    avg = summary.average_rows(rows)
    assert avg["collision"] == pytest.approx(2.0) and avg["n"] == 3 and avg["x"] == 2.0
    assert summary.json_safe({"a": [math.nan, 1.0], "b": math.inf}) == {"a": [None, 1.0], "b": None}


def test_dipp_row_rates_in_percent_and_valid_counts():
    records = [
        {"collision": 1.0, "red_light_dipp": 0.0, "acc": 2.0, "prediction_ade_dipp": math.nan},
        {"collision": 0.0, "red_light_dipp": 0.0, "acc": 4.0, "prediction_ade_dipp": 1.5},
        {"collision": math.nan, "red_light_dipp": 1.0, "acc": math.nan, "prediction_ade_dipp": 0.5},
    ]
    row = summary.dipp_row(records, "m", frames_note="x")
    assert row["collision"] == pytest.approx(50.0) and row["red_light_dipp"] == pytest.approx(100 / 3)
    assert row["acc"] == pytest.approx(3.0) and row["prediction_ade_dipp"] == pytest.approx(1.0)
    assert math.isnan(row["jerk"]) and row["frames"] == 3 and row["frames_note"] == "x"
    assert summary.valid_counts(records, ("collision", "jerk")) == {"collision": 2, "jerk": 0}


def test_out_of_domain_averages_pptil_batch_groups_and_pools_neighbours():
    # PP-TIL's test: per batch of 64 and behaviour class, rates over the group's frames and
    # prediction errors pooled over the group's neighbours; then the mean over groups.
    def out(batch, cls, ade, agents, collision, feats):
        r = _rec("out", 1, cls, feats, prediction_ade=ade, prediction_agents=agents, collision=collision)
        return r | {"model": "m", "test_batch": batch}

    records = [
        out(0, "straight", 1.0, 1.0, 1.0, [0.0] * 7),
        out(0, "straight", 3.0, 3.0, 0.0, [0.4] * 7),  # group (0, straight): ADE (1 + 9) / 4
        out(0, "straight", math.nan, math.nan, 0.0, [0.2] * 7),  # no neighbour: rate only
        out(1, "straight", 0.5, 2.0, 0.0, [0.5] * 7),  # group (1, straight)
        out(0, "turn", 2.0, 1.0, 1.0, [0.3] * 7),  # group (0, turn)
    ]
    s = summary.summarise(records, {(1, "straight"): [0.1] * 7, (1, "turn"): [0.3] * 7})
    assert s["out"]["metrics"]["prediction_ade"] == pytest.approx((2.5 + 0.5 + 2.0) / 3)
    assert s["out"]["metrics"]["collision"] == pytest.approx((1 / 3 + 0.0 + 1.0) / 3)
    assert s["out"]["per_class"]["straight"]["prediction_ade"] == pytest.approx(1.5)
    cells = {"u1/straight/b0": 0.1, "u1/straight/b1": 0.4, "u1/turn/b0": 0.0}
    assert s["out"]["style_cells"] == pytest.approx(cells)
    # DIPP's aggregation of the same frames differs: the mean of the frame means
    assert summary.dipp_row([{"prediction_ade_dipp": r["prediction_ade"]} for r in records], "m")[
        "prediction_ade_dipp"
    ] == pytest.approx((1 + 3 + 0.5 + 2) / 4)
