"""`python -m dipp_til.data process` end to end on the real WOMD scenarios (in-process `main`).

Test inputs are built in tmp_path by re-writing the real scenario records (never copied into the repo).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import process, womd
from dipp_til.data.dataset import FrameDataset, collate_frames, load_frame
from dipp_til.data.tfrecord import read_records

pytestmark = [pytest.mark.womd, pytest.mark.slow]
FIRST = "motion_data_one_scenario.tfrecord"  # parked SDC: needs --ego auto


def _main(load: Path | str, save: Path, *extra: str) -> tuple[int, dict]:
    rc = process.main(["--load_path", str(load), "--save_path", str(save), "--workers", "1", *extra])
    return rc, json.loads((save / "process_summary.json").read_text())


def _frame_steps(frame_ids: list[str], sid: str) -> list[int]:
    return sorted(int(f.rsplit("_", 1)[1]) for f in frame_ids if f.rsplit("_", 1)[0] == sid)


def test_real_womd_files(womd_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "frames"
    rc, rep = _main(womd_dir, out, "--ego", "auto", "--workers", "2")  # one process per file
    assert rc == 0
    assert rep["files"] == 2 and rep["scenarios"] == 2 and rep["corrupt_records"] == 0 and not rep["errors"]
    ids = FrameDataset(out).frame_ids
    assert len(ids) == rep["frames_written"] > 0
    assert rep["frames_written"] + rep["frames_skipped_total"] == 6  # t = 20, 30, 40 in each 91-step scenario
    for sid in ("637f20cafde22ff8", "ee519cf571686d19"):
        assert set(_frame_steps(ids, sid)) <= {20, 30, 40}
    ds = FrameDataset(out)
    batch = collate_frames([ds[i] for i in range(len(ds))])
    assert batch.frame_ids == ids and batch.map_lanes.shape == (len(ids), 11, 6, 100, 17)
    # ego at the origin with heading 0 at t, in every frame
    np.testing.assert_allclose(batch.current_state[:, 0, :3].numpy(), 0.0, atol=1e-4)
    assert not list(out.glob(".*.tmp"))


@pytest.fixture(scope="module")
def corrupt_run(womd_dir: Path, tmp_path_factory) -> dict:
    """bad.tfrecord = [S as x1, S as x2 (flipped byte), S as x3], good.tfrecord = [S as y1]; S: first file."""
    root = tmp_path_factory.mktemp("corrupt")
    (scenario,) = womd.read_scenarios(womd_dir / FIRST)

    def renamed(sid: str):
        s = type(scenario)()
        s.CopyFrom(scenario)
        s.scenario_id = sid
        return s

    inputs = root / "in"
    womd.write_scenarios(inputs / "bad.tfrecord", [renamed("x1"), renamed("x2"), renamed("x3")])
    womd.write_scenarios(inputs / "good.tfrecord", [renamed("y1")])
    offsets = [o for o, _ in read_records(inputs / "bad.tfrecord")]
    data = bytearray((inputs / "bad.tfrecord").read_bytes())
    data[(offsets[1] + offsets[2]) // 2] ^= 0xFF  # a byte in the middle of the middle record
    (inputs / "bad.tfrecord").write_bytes(bytes(data))
    out = root / "out"
    rc, rep = _main(inputs, out, "--ego", "auto")
    return {"root": root, "inputs": inputs, "out": out, "rc": rc, "report": rep, "offset": offsets[1]}


def test_corrupt_record_counted_and_rest_written(corrupt_run: dict) -> None:
    rep, out = corrupt_run["report"], corrupt_run["out"]
    assert corrupt_run["rc"] == 0
    assert rep["corrupt_records"] == 1 and rep["corrupt"][0]["offset"] == corrupt_run["offset"]
    assert rep["corrupt"][0]["path"].endswith("bad.tfrecord") and rep["scenarios"] == 3
    ids = FrameDataset(out).frame_ids
    steps = _frame_steps(ids, "x1")
    assert steps and _frame_steps(ids, "x3") == steps and _frame_steps(ids, "y1") == steps
    assert _frame_steps(ids, "x2") == []
    for t in steps:  # the same scenario under three names gives identical frames
        a, b = load_frame(out / f"x1_{t}.npz"), load_frame(out / f"y1_{t}.npz")
        assert all(np.array_equal(a[k], b[k]) for k in a)


def test_strict_fails_on_the_same_damage(corrupt_run: dict) -> None:
    out = corrupt_run["root"] / "strict"
    shutil.copytree(corrupt_run["out"], out)  # finished files are resumed: damage is still reported
    rc, rep = _main(corrupt_run["inputs"], out, "--ego", "auto", "--resume", "--strict")
    assert rc == 1 and rep["corrupt_records"] == 1 and rep["files_resumed"] == 2


def test_resume_after_interruption(corrupt_run: dict) -> None:
    out = corrupt_run["root"] / "resume"
    shutil.copytree(corrupt_run["out"], out)
    complete = {p.name: load_frame(p) for p in out.glob("*.npz")}
    # Simulate a run killed while working on good.tfrecord: its marker and frames are gone except one,
    # and a writer left a partial temp file behind.
    shutil.rmtree(out / process.DONE_DIR)
    deleted = sorted(out.glob("y1_*.npz"))[1:] + sorted(out.glob("x1_*.npz"))[:1]
    for p in deleted:
        p.unlink()
    dead_pid = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                                  capture_output=True, text=True, check=True).stdout)  # fmt: skip
    (out / f".y1_40.npz.{process.pio._HOST}.{dead_pid}.tmp").write_bytes(b"\x50\x4b partial")
    rc, rep = _main(corrupt_run["inputs"], out, "--ego", "auto", "--resume")
    assert rc == 0
    assert sorted(p.name for p in out.glob("*.npz")) == sorted(complete)  # same set, no duplicates
    assert not list(out.glob(".*.tmp"))
    assert rep["frames_written"] == len(deleted)
    assert rep["frames_existing"] == len(complete) - rep["frames_written"]
    for name, arrays in complete.items():
        again = load_frame(out / name)
        assert all(np.array_equal(arrays[k], again[k]) for k in arrays)


@pytest.mark.parametrize("progress", [True, False])
def test_no_progress_turns_the_files_bar_off(corrupt_run: dict, capsys, progress: bool) -> None:
    out = corrupt_run["root"] / f"bar{progress}"
    shutil.copytree(corrupt_run["out"], out)
    flag = "--progress" if progress else "--no-progress"
    rc, rep = _main(corrupt_run["inputs"], out, "--ego", "auto", "--resume", flag)
    assert rc == 0 and rep["files_resumed"] == 2
    assert ("process: 100%" in capsys.readouterr().err) == progress
