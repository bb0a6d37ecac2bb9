"""Cell bundles (`transfer`): what the intervals read survives export → import exactly, and only missing
cells are added."""

from __future__ import annotations

import csv
import json

import numpy as np

from dipp_til.experiments import stats, transfer
from dipp_til.experiments.runner import CELLS_FILE, load_done


def _frames_csv(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, [*stats.FRAME_COLUMNS, "frame_id", "acc"])
        writer.writeheader()
        writer.writerows(rows)


def _study(tmp_path):
    """A cell folder with two recorded cells; one metric column is not float32-exact (0.1), one is blank."""
    cells = tmp_path / "study" / "cells"
    rng = np.random.default_rng(0)
    records = []
    for n, key in enumerate(("nn-nn-til-equal/u1/aaaa", "nn-none-equal/u1/bbbb")):
        rows = []
        for i in range(6):
            row = {c: repr(float(np.float32(rng.normal()))) for c in stats.FRAME_COLUMNS}
            row.update(model=f"m{n}", domain=("in", "out")[i % 2], user="1", **{"class": "turn"})
            row.update(plan_error_1s="0.1", red_light="" if i == 0 else "0.0", frame_id=f"f{i}", acc="9.5")
            rows.append(row)
        frames = cells / "cells" / key.replace("/", "__") / "eval" / "frames.csv"
        _frames_csv(frames, rows)
        records.append({"key": key, "frames": str(frames), "row": {"style_error_out": 0.1 * n}})
    (cells / CELLS_FILE).write_text("".join(json.dumps(r) + "\n" for r in records))
    return cells


def _units(record):
    return stats.load_units(record["frames"], {(1, "turn"): [0.0] * 7})


def test_round_trip_keeps_every_value_the_intervals_read(tmp_path):
    cells = _study(tmp_path)
    bundle = tmp_path / "bundle"
    assert transfer.export_cells(cells, bundle) == 2
    with np.load(next((bundle / "frames").glob("nn-nn-til*.npz"))) as data:
        assert data["plan_error_1s"].dtype == np.float64  # 0.1 is not a float32
        assert data["prediction_ade"].dtype == np.float32
        assert set(data.files) == set(stats.FRAME_COLUMNS)  # columns the report does not read stay behind
    target = tmp_path / "elsewhere" / "cells"
    assert transfer.import_cells(bundle, target) == 2
    before, after = load_done(cells), load_done(target)
    assert set(before) == set(after)
    for key, record in before.items():
        assert after[key]["row"] == record["row"] and after[key]["imported_from"] == str(bundle)
        for a, b in zip(_units(record), _units(after[key]), strict=True):
            assert (a.user, a.model) == (b.user, b.model)
            for d in ("in", "out"):
                fa, fb = a.frames[d], b.frames[d]
                assert len(fa) == len(fb) > 0 and list(fa.classes) == list(fb.classes)
                assert np.array_equal(fa.features, fb.features)
                for m in stats.METRIC_KEYS:
                    assert np.array_equal(fa.metrics[m], fb.metrics[m], equal_nan=True)
    assert np.isnan(_units(after["nn-nn-til-equal/u1/aaaa"])[0].frames["in"].metrics["red_light"][0])


def test_import_adds_only_missing_cells(tmp_path):
    cells = _study(tmp_path)
    bundle = tmp_path / "bundle"
    transfer.export_cells(cells, bundle)
    lines = (cells / CELLS_FILE).read_text().splitlines()
    (cells / CELLS_FILE).write_text(lines[0] + "\n")  # the study kept its first cell only
    assert transfer.import_cells(bundle, cells) == 1
    done = load_done(cells)
    assert len(done) == 2 and "imported_from" not in done["nn-nn-til-equal/u1/aaaa"]
    assert transfer.import_cells(bundle, cells) == 0
