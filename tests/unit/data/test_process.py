"""`process` orchestration with a fake frame extractor: counts, corruption, resume, shards, splits, CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import __main__ as data_main
from dipp_til.data import process, schema, womd
from dipp_til.data.dataset import FrameDataset
from dipp_til.data.tfrecord import read_records
from dipp_til.types import FRAME_SHAPES

Frame = namedtuple("Frame", "frame_id t arrays skip_reason")
STEPS = (20, 30, 40)  # the fake yields frames at 20 and 30 and skips 40 ("no_lane_near_ego")


def fake_frames(scenario, config=None, ego="sdc", record=None):
    assert womd.parse_scenario(record) == scenario  # `process` hands over the bytes it parsed
    for t in STEPS:
        fid = f"{scenario.scenario_id}_{t}"
        if t == 40:
            yield Frame(fid, t, None, "no_lane_near_ego")
        else:
            yield Frame(fid, t, {k: np.full(s, t, np.float32) for k, s in FRAME_SHAPES.items()}, None)


@pytest.fixture(autouse=True)
def _fake(monkeypatch):
    monkeypatch.setattr(process, "_frames_fn", lambda: fake_frames)


def write_file(path: Path, ids: list[str]) -> Path:
    womd.write_scenarios(path, [schema.Scenario(scenario_id=i, timestamps_seconds=[0.0] * 91) for i in ids])
    return path


@pytest.fixture
def inputs(tmp_path: Path) -> Path:
    d = tmp_path / "in"
    write_file(d / "a.tfrecord", ["a0", "a1", "a2"])
    write_file(d / "b.tfrecord", ["b0", "b1", "b2"])
    return d


def expected(ids) -> list[str]:
    return sorted(f"{i}_{t}" for i in ids for t in (20, 30))


def run(load: Path, save: Path, *extra: str) -> tuple[int, dict]:
    rc = process.main(["--load_path", str(load), "--save_path", str(save), "--workers", "1", *extra])
    name = next(save.glob("process_summary*.json"))
    return rc, json.loads(name.read_text())


def test_frames_written_and_counted(inputs: Path, tmp_path: Path) -> None:
    rc, rep = run(inputs, tmp_path / "out")
    assert rc == 0
    assert FrameDataset(tmp_path / "out").frame_ids == expected(["a0", "a1", "a2", "b0", "b1", "b2"])
    assert (rep["files"], rep["records"], rep["scenarios"], rep["frames_written"]) == (2, 6, 6, 12)
    assert rep["frames_skipped"] == {"no_lane_near_ego": 6} and rep["corrupt_records"] == 0
    item = FrameDataset(tmp_path / "out")[0]
    assert item["frame_id"] == "a0_20" and float(item["ref_line"][0, 0]) == 20.0


def test_corrupt_middle_record_keeps_everything_else(inputs: Path, tmp_path: Path) -> None:
    path = inputs / "a.tfrecord"
    offsets = [o for o, _ in read_records(path)]
    data = bytearray(path.read_bytes())
    data[offsets[1] + 14] ^= 0x01  # inside record a1's payload
    path.write_bytes(bytes(data))
    rc, rep = run(inputs, tmp_path / "out")
    assert rc == 0
    assert FrameDataset(tmp_path / "out").frame_ids == expected(["a0", "a2", "b0", "b1", "b2"])
    assert rep["corrupt_records"] == 1
    assert rep["corrupt"] == [{"path": str(path), "offset": offsets[1], "reason": "data CRC mismatch"}]
    rc_strict, _ = run(inputs, tmp_path / "out2", "--strict")
    assert rc_strict == 1


def test_interrupted_run_then_resume(inputs: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "out"
    written = []

    def dying(scenario, config=None, ego="sdc", record=None):
        for fr in fake_frames(scenario, record=record):
            if len(written) == 3:
                raise KeyboardInterrupt  # the run is killed part-way through file a
            written.append(fr.frame_id)
            yield fr

    monkeypatch.setattr(process, "_frames_fn", lambda: dying)
    with pytest.raises(KeyboardInterrupt):
        process.main(["--load_path", str(inputs), "--save_path", str(out), "--workers", "1"])
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = out / f".a1_30.npz.{process.pio._HOST}.{int(dead.stdout)}.tmp"
    stale.write_bytes(b"half a frame")  # what a killed writer leaves behind
    assert not (out / process.DONE_DIR).exists()

    monkeypatch.setattr(process, "_frames_fn", lambda: fake_frames)
    rc, rep = run(inputs, out, "--resume")
    assert rc == 0
    ids = expected(["a0", "a1", "a2", "b0", "b1", "b2"])
    assert sorted(p.stem for p in out.glob("*.npz")) == ids
    assert not list(out.glob(".*.tmp"))
    assert rep["frames_existing"] == 2 and rep["frames_written"] == len(ids) - 2  # a0_20, a0_30 survived

    rc, rep = run(inputs, out, "--resume")  # everything done: both files skipped by their markers
    assert rc == 0 and rep["files_resumed"] == 2 and rep["frames_written"] == 0
    assert rep["frames_existing"] == len(ids) and rep["frames_skipped"] == {"no_lane_near_ego": 6}


def test_shards_partition_sorted_files(tmp_path: Path) -> None:
    d = tmp_path / "in"
    for k in range(5):
        write_file(d / f"f{k}.tfrecord", [f"s{k}"])
    seen = []
    for shard in range(2):
        out = tmp_path / f"out{shard}"
        rc = process.main(["--load_path", str(d), "--save_path", str(out), "--workers", "1",
                           "--shard", str(shard), "--num_shards", "2"])  # fmt: skip
        assert rc == 0
        assert (out / f"process_summary.shard{shard:05d}-of-00002.json").is_file()
        seen.append(sorted(p.stem for p in out.glob("*.npz")))
    assert seen[0] == expected(["s0", "s2", "s4"]) and seen[1] == expected(["s1", "s3"])


def test_test_fraction_splits_by_file(tmp_path: Path) -> None:
    d = tmp_path / "in"
    for k in range(5):
        write_file(d / f"training.tfrecord-{k:05d}-of-00005", [f"s{k}"])
    out = tmp_path / "out"
    rc, rep = run(d, out, "--test_fraction", "0.3")  # ceil(1.5) = 2 test files
    assert rc == 0
    assert FrameDataset(out / "train").frame_ids == expected(["s0", "s1", "s2"])
    assert FrameDataset(out / "test").frame_ids == expected(["s3", "s4"])


def test_glob_and_parallel_workers(inputs: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    rc = process.main(["--load_path", str(inputs / "*.tfrecord"), "--save_path", str(out), "--workers", "2"])
    assert rc == 0
    assert sorted(p.stem for p in out.glob("*.npz")) == expected(["a0", "a1", "a2", "b0", "b1", "b2"])


def test_failing_scenario_is_counted(inputs: Path, tmp_path: Path, monkeypatch) -> None:
    def flaky(scenario, config=None, ego="sdc", record=None):
        if scenario.scenario_id == "b1":
            raise RuntimeError("boom")
        yield from fake_frames(scenario, record=record)

    monkeypatch.setattr(process, "_frames_fn", lambda: flaky)
    rc, rep = run(inputs, tmp_path / "out")
    assert rc == 0 and rep["frames_written"] == 10
    assert len(rep["errors"]) == 1 and "b1" in rep["errors"][0] and "boom" in rep["errors"][0]
    assert run(inputs, tmp_path / "out2", "--strict")[0] == 1


def test_nothing_written_is_failure(inputs: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(
        process, "_frames_fn", lambda: lambda s, config=None, ego="sdc", record=None: iter([])
    )
    assert run(inputs, tmp_path / "out")[0] == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["--save_path", "{save}"],
        ["--load_path", "{missing}", "--save_path", "{save}"],
        ["--load_path", "{inputs}", "--save_path", "{save}", "--shard", "2", "--num_shards", "2"],
        ["--load_path", "{inputs}", "--save_path", "{save}", "--num_shards", "0"],
        ["--load_path", "{inputs}", "--save_path", "{save}", "--workers", "0"],
        ["--load_path", "{inputs}", "--save_path", "{save}", "--test_fraction", "1.5"],
        ["--load_path", "{inputs}", "--save_path", "{save}", "--ego", "ghost"],
    ],
)
def test_bad_cli_values_exit_2_and_write_nothing(inputs: Path, tmp_path: Path, argv: list[str]) -> None:
    paths = {"save": str(tmp_path / "out"), "missing": str(tmp_path / "nope"), "inputs": str(inputs)}
    with pytest.raises(SystemExit) as err:
        process.main([a.format(**paths) for a in argv])
    assert err.value.code == 2
    assert not (tmp_path / "out").exists()


def test_module_dispatch(inputs: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as err:
        data_main.main(["nonsense"])
    assert err.value.code == 2
    out = tmp_path / "out"
    assert (
        data_main.main(["process", "--load_path", str(inputs), "--save_path", str(out), "--workers", "1"])
        == 0
    )
    assert len(list(out.glob("*.npz"))) == 12


def test_stale_temp_cleanup_keeps_live_and_foreign_writers(tmp_path: Path) -> None:
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)  # fmt: skip
    host = process.pio._HOST
    names = {"dead": f".f_20.npz.{host}.{dead}.tmp", "live": f".f_30.npz.{host}.{os.getpid()}.tmp",
             "foreign": f".f_40.npz.otherhost.{dead}.tmp"}  # fmt: skip
    for n in names.values():
        (tmp_path / n).write_bytes(b"x")
    assert process.pio.remove_stale_temps(tmp_path) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([names["live"], names["foreign"]])


def test_write_frame_rejects_contract_violations(tmp_path: Path) -> None:
    frame = {k: np.zeros(s, np.float32) for k, s in FRAME_SHAPES.items()}
    frame["ego"] = np.zeros((20, 8), np.float64)
    with pytest.raises(ValueError, match="ego is float64"):
        process.pio.write_frame(tmp_path / "x_20.npz", frame)
    assert list(tmp_path.iterdir()) == []


def test_dead_worker_fails_only_its_file(inputs: Path, tmp_path: Path, monkeypatch) -> None:
    def killer(scenario, config=None, ego="sdc", record=None):
        if scenario.scenario_id == "b1":
            os._exit(3)  # e.g. the kernel's OOM killer
        yield from fake_frames(scenario, record=record)

    monkeypatch.setattr(process, "_frames_fn", lambda: killer)
    out = tmp_path / "out"
    rc = process.main(["--load_path", str(inputs), "--save_path", str(out), "--workers", "2"])
    rep = json.loads((out / "process_summary.json").read_text())
    assert rc == 0 and len(rep["errors"]) == 1 and "b.tfrecord" in rep["errors"][0]
    assert sorted(p.stem for p in out.glob("*.npz")) == expected(["a0", "a1", "a2", "b0"])
    assert [p.name.split(".")[0] for p in (out / process.DONE_DIR).iterdir()] == [
        "a"
    ]  # b is redone on resume


def test_undecodable_record_is_counted_as_corrupt(tmp_path: Path) -> None:
    from dipp_til.data.tfrecord import write_records

    good = [schema.Scenario(scenario_id=i).SerializeToString() for i in ("c0", "c1")]
    write_records(tmp_path / "in" / "c.tfrecord", [good[0], b"\x2a\xff\xff\xff", good[1]])
    rc, rep = run(tmp_path / "in", tmp_path / "out")
    assert rc == 0 and rep["records"] == 3 and rep["scenarios"] == 2
    assert rep["corrupt_records"] == 1 and rep["corrupt"][0]["reason"].startswith("not a Scenario")
    assert sorted(p.stem for p in (tmp_path / "out").glob("*.npz")) == expected(["c0", "c1"])
