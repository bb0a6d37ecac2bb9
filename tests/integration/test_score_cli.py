"""`python -m dipp_til.evaluation score` main() on tiny hand-built frames (and the real DIPP frames)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dipp_til.data.dataset import load_frame
from dipp_til.data.frame_factory import write_turning_frames
from dipp_til.evaluation import dipp_metrics
from dipp_til.evaluation.__main__ import main
from dipp_til.evaluation.score import SCORE_KEYS
from dipp_til.types import ScenarioBatch

DIPP_COLUMNS = [
    "collision",
    "red_light_dipp",
    "off_route_dipp",
    "acc",
    "jerk",
    "lat_acc",
    "human_acc",
    "human_jerk",
    "human_lat_acc",
    "plan_error_1s",
    "plan_error_3s",
    "plan_error_5s",
    "prediction_ade_dipp",
    "prediction_fde_dipp",
]
PPTIL_COLUMNS = [
    "red_light",
    "red_light_overshoot",
    "off_route",
    "route_distance",
    "prediction_ade",
    "prediction_fde",
    "prediction_agents",
]
REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dipp_reference"


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("score") / "test"
    write_turning_frames(root, 4, seed=5)  # scn000 (red light 15 m ahead) … scn003
    return root


def _plans(root: Path, ids: list[str], stopped: set[int] = frozenset()) -> dict[str, np.ndarray]:
    gts = [load_frame(root / f"{i}.npz")["gt_future_states"] for i in ids]
    plans = np.stack([g[0, :, :3] for g in gts]).astype(np.float32)  # the logged future as the plan
    for k in stopped:
        plans[k] = 0.0
    return {"frame_ids": np.array(ids), "plans": plans, "predictions": np.stack([g[1:, :, :3] for g in gts])}


def _run(tmp_path, root, arrays, name="p"):
    path = tmp_path / f"{name}.npz"
    np.savez(path, **arrays)
    out = tmp_path / f"out_{name}"
    return main(["score", "--test_set", str(root), "--plans", str(path), "--out", str(out)]), out


def test_score_writes_one_row_per_plan_with_both_metric_sets(frames, tmp_path):
    ids = ["scn001_20", "scn000_20", "scn000_20", "scn003_20"]
    rc, out = _run(tmp_path, frames, _plans(frames, ids, stopped={2}))
    assert rc == 0
    rows = list(csv.DictReader((out / "frames.csv").open()))
    assert [r["frame_id"] for r in rows] == ids
    assert list(rows[0]) == ["frame_id", *DIPP_COLUMNS, *PPTIL_COLUMNS]
    assert all(r[k] in ("0", "1") for r in rows for k in ("collision", "red_light_dipp", "off_route_dipp"))
    # the logged future scores zero plan error and its own dynamics; it runs the 15 m red light
    assert all(float(r["plan_error_5s"]) == 0.0 for i, r in enumerate(rows) if i != 2)
    assert float(rows[1]["acc"]) == pytest.approx(float(rows[1]["human_acc"]))
    assert rows[1]["red_light_dipp"] == "1" and rows[1]["red_light"] == "1"
    # the stopped plan on the same frame: no red light, no dynamics, the same human ones
    assert rows[2]["red_light_dipp"] == "0" and float(rows[2]["acc"]) == 0.0
    assert rows[2]["human_jerk"] == rows[1]["human_jerk"]
    assert float(rows[0]["prediction_ade_dipp"]) == 0.0  # predictions = logged neighbours
    # the same numbers as the metric functions on the loaded frame
    frame = ScenarioBatch.from_arrays({k: v[None] for k, v in load_frame(frames / "scn003_20.npz").items()})
    plan = torch.from_numpy(_plans(frames, ["scn003_20"])["plans"]).double()
    ref = dipp_metrics.dipp_metrics(
        plan, None, frame.ref_line.double(), frame.current_state.double(), frame.ground_truth.double()
    )
    assert float(rows[3]["lat_acc"]) == pytest.approx(ref["lat_acc"].value.item(), rel=1e-9)
    report = json.loads((out / "summary.json").read_text())
    assert report["plans"] == 4 and report["unique_frames"] == 3 and report["with_predictions"]
    assert report["dipp"]["red_light_dipp"] == pytest.approx(
        100.0 * np.mean([float(r["red_light_dipp"]) for r in rows])
    )
    assert report["dipp"]["acc"] == pytest.approx(np.mean([float(r["acc"]) for r in rows]))
    assert report["valid_plans"]["plan_error_1s"] == 4
    md = (out / "summary.md").read_text()
    assert "### DIPP's metrics" in md and "### PP-TIL's metrics" in md and "| plans | 4 |" in md


def test_score_without_predictions_leaves_them_undefined(frames, tmp_path):
    arrays = _plans(frames, ["scn002_20"])
    del arrays["predictions"]
    rc, out = _run(tmp_path, frames, arrays)
    assert rc == 0
    (row,) = list(csv.DictReader((out / "frames.csv").open()))
    assert math.isnan(float(row["prediction_ade_dipp"])) and math.isnan(float(row["prediction_fde"]))
    report = json.loads((out / "summary.json").read_text())
    assert report["dipp"]["prediction_ade_dipp"] is None and report["valid_plans"]["prediction_ade_dipp"] == 0


def _bad_cases(frames):
    good = _plans(frames, ["scn000_20", "scn001_20"])
    nan = {**good, "plans": good["plans"].copy()}
    nan["plans"][1, 7, 0] = np.nan
    inf = {**good, "predictions": good["predictions"].copy()}
    inf["predictions"][0, 0, 0, 0] = np.inf
    return {
        "unknown frame id": {**good, "frame_ids": np.array(["scn000_20", "nope_20"])},
        "has shape (2, 49, 3)": {**good, "plans": good["plans"][:, :49]},
        "predictions has shape": {**good, "predictions": good["predictions"][:, :5]},
        "plans has non-finite": nan,
        "predictions has non-finite": inf,
        "missing key": {"frame_ids": good["frame_ids"]},
        "frame_ids must be": {**good, "frame_ids": np.arange(2)},
    }


def test_bad_inputs_exit_2_name_the_problem_and_write_nothing(frames, tmp_path, capsys):
    for i, (message, arrays) in enumerate(_bad_cases(frames).items()):
        rc, out = _run(tmp_path, frames, arrays, name=f"bad{i}")
        assert rc == 2 and not out.exists(), message
        assert message in capsys.readouterr().err
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    out = tmp_path / "o"
    assert main(["score", "--test_set", str(frames), "--plans", str(garbage), "--out", str(out)]) == 2
    assert "unreadable plans file" in capsys.readouterr().err
    good = tmp_path / "bad0.npz"
    assert main(["score", "--test_set", str(tmp_path / "none"), "--plans", str(good), "--out", str(out)]) == 2
    assert not out.exists()
    with pytest.raises(SystemExit) as exc:
        main(["score", "--plans", str(good), "--out", str(out)])
    assert exc.value.code == 2


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/dipp_reference not available")
def test_score_real_dipp_frames_with_their_logged_futures(tmp_path):
    ids = sorted(p.stem for p in REAL.glob("*.npz"))
    arrays = _plans(REAL, ids)
    rc, out = _run(tmp_path, REAL, arrays)
    assert rc == 0
    rows = list(csv.DictReader((out / "frames.csv").open()))
    assert len(rows) == len(ids) == 6 and set(rows[0]) == {"frame_id", *SCORE_KEYS}
    for r in rows:
        assert float(r["plan_error_3s"]) == 0.0
        for k in ("acc", "jerk", "lat_acc"):
            assert float(r[k]) == pytest.approx(float(r[f"human_{k}"]), rel=1e-6, abs=1e-6)
