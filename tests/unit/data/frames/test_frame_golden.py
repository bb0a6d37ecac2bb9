"""Frames unchanged by the processing speed-ups: fingerprints recorded before them.

`golden_fingerprints.json` holds `frame_fingerprint.scenario_fingerprint` of every frame of the grid
scenario and of the real WOMD samples (`--ego auto` / `sdc`), written by the code before the speed-ups.
Real entries are skipped when ../shared is absent.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from tests.unit.data.frames.frame_fingerprint import scenario_fingerprint
from tests.unit.data.frames.frame_scenes import WOMD_DIR, grid_scenario, load_real

GOLDEN = json.loads((Path(__file__).with_name("golden_fingerprints.json")).read_text())
RTOL, ATOL = 1e-7, 1e-3  # far above cross-CPU rounding noise, far below any real change


def _assert_same(now: dict, before: dict) -> None:
    assert list(now) == list(before)  # frame ids in order
    for fid, fp in before.items():
        if not isinstance(fp, dict):
            assert now[fid] == fp, fid  # skip reason
            continue
        assert sorted(now[fid]) == sorted(fp), fid
        for key, values in fp.items():
            np.testing.assert_allclose(now[fid][key], values, rtol=RTOL, atol=ATOL, err_msg=f"{fid} {key}")


def test_grid_scenario_frames_unchanged():
    _assert_same(scenario_fingerprint(grid_scenario()), GOLDEN["grid"])


@pytest.mark.womd
@pytest.mark.parametrize("case", [k for k in GOLDEN if k != "grid"])
def test_real_sample_frames_unchanged(case):
    name, ego = case.split("/")
    if not (WOMD_DIR / name).exists():
        pytest.skip("real WOMD samples not available")
    _assert_same(scenario_fingerprint(load_real(name), ego), GOLDEN[case])
