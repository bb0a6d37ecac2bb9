"""Hierarchical bootstrap (known answers, agreement with evaluation.summary) and the claim calls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dipp_til.evaluation import summary
from dipp_til.evaluation.open_loop import write_records
from dipp_til.experiments import findings as fnd
from dipp_til.experiments.recovery import purity, scenario_of
from dipp_til.experiments.stats import Estimate, bootstrap_column, bootstrap_row, load_units, unit_values

FEATS = summary.FEATURE_KEYS


def _record(model, domain, user, cls, i, collision, feat):
    r = {"model": model, "domain": domain, "user": user, "class": cls, "frame_id": f"s{i}_20"}
    r.update({k: math.nan for k in ("plan_error_1s", "plan_error_3s", "red_light", "off_route",
                                     "prediction_ade", "prediction_fde")})  # fmt: skip
    r.update(plan_error_3s=0.1 * i, collision=collision)
    r.update({k: feat + 0.01 * j for j, k in enumerate(FEATS)})
    return r


def _records(rng, users=(1, 2), models=("rep0", "rep1"), n=20):
    rows = []
    for u in users:
        for m in models:
            for i in range(n):
                cls = "straight" if i % 2 else "turn"
                rows.append(_record(f"{m}-user{u}", "in", u, cls, i, math.nan, rng.normal(0.1 * u, 0.02)))
                rows.append(
                    _record(
                        f"{m}-user{u}", "out", u, cls, i, float(rng.random() < 0.3), rng.normal(0.2, 0.05)
                    )
                )
    return rows


EXPECT = {(u, c): [0.1 * u + 0.01 * j for j in range(7)] for u in (1, 2) for c in ("straight", "turn")}


def test_unit_values_match_evaluation_summary(tmp_path):
    rows = _records(np.random.default_rng(0))
    write_records(tmp_path / "frames.csv", rows)
    units = load_units(tmp_path / "frames.csv", EXPECT)
    assert len(units) == 4 and {(u.user, u.model) for u in units} == {
        (1, "rep0-user1"),
        (1, "rep1-user1"),
        (2, "rep0-user2"),
        (2, "rep1-user2"),
    }
    for unit in units:
        mine = [r for r in rows if r["model"] == unit.model]
        expected = summary.summarise(mine, {k: v for k, v in EXPECT.items() if k[0] == unit.user})
        assert unit_values(unit, "style_error_out")[0] == pytest.approx(expected["out"]["style_error"])
        assert unit_values(unit, "style_error_in")[0] == pytest.approx(expected["in"]["style_error"])
        assert unit_values(unit, "collision")[0] == pytest.approx(
            100 * expected["out"]["metrics"]["collision"]
        )
        assert unit_values(unit, "plan_error_3s")[0] == pytest.approx(
            expected["in"]["metrics"]["plan_error_3s"]
        )
        assert math.isnan(unit_values(unit, "red_light")[0])


def test_untrained_model_frames_serve_every_user(tmp_path):
    rows = [r for r in _records(np.random.default_rng(1), models=("pre",)) if r["domain"] == "in"]
    other = _records(np.random.default_rng(2), users=(1,), models=("x",))
    rows += [dict(r, user=0, model="pre") for r in other if r["domain"] == "out"]
    for r in rows:
        r["model"] = "pre"
    write_records(tmp_path / "frames.csv", rows)
    units = load_units(tmp_path / "frames.csv", EXPECT)
    assert [u.user for u in units] == [1, 2]
    assert all(len(u.frames["out"]) == 20 for u in units)


def test_bootstrap_known_answers(tmp_path):
    rows = _records(np.random.default_rng(3))
    write_records(tmp_path / "frames.csv", rows)
    units = load_units(tmp_path / "frames.csv", EXPECT)
    est, boot = bootstrap_column(units, "collision", 400, seed=5)
    pooled = 100 * np.mean([r["collision"] for r in rows if r["domain"] == "out"])
    assert est.value == pytest.approx(pooled)  # equal frame counts: mean of unit means = pooled mean
    assert est.low < est.value < est.high and 0 <= est.low and est.high <= 100
    assert (est.units, est.frames) == (4, 80) and boot.shape == (400,)
    again, _ = bootstrap_column(units, "collision", 400, seed=5)
    assert again == est  # seeded
    for r in rows:  # no variation at all → a zero-width interval at the value
        r["collision"] = 1.0 if r["domain"] == "out" else math.nan
    write_records(tmp_path / "flat.csv", rows)
    flat = bootstrap_row(load_units(tmp_path / "flat.csv", EXPECT), 50)["collision"]
    assert (flat.value, flat.low, flat.high) == (100.0, 100.0, 100.0)


def _row(part, structure, label, value, half=0.01, x=None, **more):
    est = {"style_error_out": Estimate(value, value - half, value + half, 6, 3000)}
    est.update({k: Estimate(v, v - half, v + half, 6, 3000) for k, v in more.items()})
    return fnd.ResultRow(part, structure, label, x, est)


def test_claim_calls_follow_the_intervals():
    a, b = Estimate(1, 0.9, 1.1, 1, 1), Estimate(2, 1.8, 2.2, 1, 1)
    assert fnd.lower(a, b) == fnd.HOLDS and fnd.lower(b, a) == fnd.NOT
    assert fnd.lower(a, Estimate(1.05, 1.0, 1.2, 1, 1)) == fnd.INCONCLUSIVE
    assert fnd.not_higher(b, a) == fnd.NOT and fnd.not_higher(a, Estimate(1.05, 1.0, 1.2, 1, 1)) == fnd.HOLDS
    assert fnd.combine([fnd.HOLDS, fnd.INCONCLUSIVE]) == fnd.INCONCLUSIVE
    assert fnd.combine([fnd.HOLDS, fnd.NOT, fnd.INCONCLUSIVE]) == fnd.NOT


def test_findings_from_rows():
    rows = [
        _row("table", "NN", "None", 0.10),
        _row("table", "NN", "NN / IL", 0.105),  # overlaps TIL? no: TIL 0.05 ± 0.01
        _row("table", "NN", "NN / TIL", 0.05),
        _row("table", "NN&CF", "None", 0.08, collision=2.0, red_light=0.0),
        _row("table", "NN&CF", "NN&CF / TIL", 0.075, collision=5.0, red_light=0.0),  # overlaps None
    ]
    rows += [_row("alpha", "NN", f"NN / TIL α={a:g}", v, x=a) for a, v in ((1.0, 0.09), (100.0, 0.05))]
    rows += [_row("steps", "NN&CF", "DIPP", v, x=float(x)) for x, v in ((0, 0.1), (100, 0.05), (300, 0.09))]
    rows += [
        _row("steps", "NN&CF", "(NN&CF)/NN&CF", v, x=float(x))
        for x, v in ((0, 0.1), (100, 0.06), (300, 0.05))
    ]
    rows += [_row("steps", "NN", "NN / IL", v, x=float(x)) for x, v in ((0, 0.1), (100, 0.07), (200, 0.04))]
    rows += [_row("steps", "NN", "(NN)/NN", v, x=float(x)) for x, v in ((0, 0.1), (100, 0.06), (200, 0.05))]
    got = {f.claim: f.verdict for f in fnd.findings(rows)}
    verdicts = list(got.values())
    assert verdicts[0] == fnd.HOLDS and verdicts[1] == fnd.HOLDS  # NN: TIL vs None / IL
    assert verdicts[2] == fnd.INCONCLUSIVE and verdicts[3] == fnd.NOT_RUN  # NN&CF vs None; no IL row
    lowest = next(v for c, v in got.items() if c.startswith("NN&CF / TIL has the lowest"))
    assert lowest == fnd.NOT  # collision 5 ± .01 is above None's 2 ± .01
    assert next(v for c, v in got.items() if c.startswith("NN / TIL: the best α")) == fnd.HOLDS
    assert next(v for c, v in got.items() if c.startswith("NN&CF / TIL: the best α")) == fnd.NOT_RUN
    assert (
        got["NN&CF: IL's out-of-domain style error turns up with more fine-tuning steps while TIL's does not"]
        == fnd.HOLDS
    )
    nn_curve = "NN: IL's out-of-domain style error turns up with more fine-tuning steps while TIL's does not"
    assert got[nn_curve] == fnd.NOT  # IL still falling significantly at 200 steps
    rows[-4] = _row("steps", "NN", "NN / IL", 0.065, x=200.0)  # ends lowest, but within the previous interval
    assert {f.claim: f.verdict for f in fnd.findings(rows)}[nn_curve] == fnd.INCONCLUSIVE


def test_recovery_helpers():
    labels = np.array(["a", "a", "b", "b", "b", "c"])
    clusters = np.array([1, 1, 1, 2, 2, 2])
    assert purity(labels, clusters) == pytest.approx(4 / 6)
    assert scenario_of("synth_00012_s7_30") == "synth_00012_s7"
