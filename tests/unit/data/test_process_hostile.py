"""`process` against hostile inputs: unsafe ids, absurd sizes, planted links, full disks,
settings changed under --resume, killed parents. Uses the real extractor only for the size case."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import guards, process, schema, womd
from dipp_til.types import FRAME_SHAPES

STEPS = (20, 30)


def fake_frames(scenario, config=None, ego="sdc", record=None):
    from collections import namedtuple

    frame = namedtuple("Frame", "frame_id t arrays skip_reason")
    for t in STEPS:
        yield frame(f"{scenario.scenario_id}_{t}", t, {k: np.full(s, t, np.float32) for k, s in
                                                       FRAME_SHAPES.items()}, None)  # fmt: skip


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(process, "_frames_fn", lambda: fake_frames)


def write_file(path: Path, ids: list[str]) -> Path:
    womd.write_scenarios(path, [schema.Scenario(scenario_id=i, timestamps_seconds=[0.0] * 91) for i in ids])
    return path


def run(load: Path, save: Path, *extra: str) -> tuple[int, dict]:
    rc = process.main(["--load_path", str(load), "--save_path", str(save), "--workers", "1", *extra])
    return rc, json.loads((save / "process_summary.json").read_text())


BAD_IDS = ["../../escaped", "/abs/escaped", "..", "a/b", ".hidden", "", "x" * 200, "nul\x00", "sp ace"]


def test_unsafe_ids_rejected_and_counted_nothing_outside(tmp_path: Path, fake) -> None:
    ins = tmp_path / "deep" / "in"
    write_file(ins / "a.tfrecord", ["good0", *BAD_IDS, "good1"])
    out = tmp_path / "deep" / "out"
    before = {p for p in tmp_path.rglob("*")}
    rc, rep = run(ins, out)
    assert rc == 0
    assert rep["scenarios_rejected"] == len(BAD_IDS)
    assert {r["reason"] for r in rep["rejected"]} == {guards.BAD_ID}
    assert sorted(p.name for p in out.glob("*.npz")) == ["good0_20.npz", "good0_30.npz", "good1_20.npz",
                                                         "good1_30.npz"]  # fmt: skip
    new = {p for p in tmp_path.rglob("*")} - before
    assert all(out in p.parents or p == out for p in new), new
    assert not Path("/abs/escaped_20.npz").exists()
    assert run(ins, tmp_path / "strict", "--strict")[0] == 1


def test_planted_links_at_temp_names_are_not_followed(tmp_path: Path, fake) -> None:
    ins = write_file(tmp_path / "in" / "a.tfrecord", ["s0"]).parent
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    host = process.pio._HOST
    for pid in range(os.getpid() - 2, os.getpid() + 3):  # the old predictable names of this writer
        for t in STEPS:
            (out / f".s0_{t}.npz.{host}.{pid}.tmp").symlink_to(victim)
    (out / "s0_20.npz").symlink_to(victim)  # even a link at the final name is replaced, not followed
    rc, _ = run(ins, out)
    assert rc == 0 and victim.read_text() == "precious"
    assert not (out / "s0_20.npz").is_symlink() and (out / "s0_20.npz").stat().st_size > 0


def test_absurd_sizes_rejected_before_allocation(tmp_path: Path) -> None:
    """One 200,000-step track plus 400 empty tracks (a 680 KB record): rejected from its counts."""
    long_track = schema.Track(id=1, object_type=1, states=[schema.ObjectState(valid=False)] * 200_000)
    empty = [schema.Track(id=i + 2, object_type=1) for i in range(400)]
    big = schema.Scenario(scenario_id="big", tracks=[long_track, *empty], sdc_track_index=0)
    ins = tmp_path / "in"
    womd.write_scenarios(ins / "a.tfrecord", [big, schema.Scenario(scenario_id="tiny")])
    assert (ins / "a.tfrecord").stat().st_size < 1_000_000
    assert guards.scenario_rejection(big)[0] == guards.TOO_LARGE
    rc, rep = run(ins, tmp_path / "out", "--ego", "auto")
    assert rc == 1  # nothing written: the only other scenario is too short
    assert rep["scenarios_rejected"] == 1 and rep["rejected"][0]["reason"] == guards.TOO_LARGE
    assert rep["frames_skipped"] == {"too_short": 1}


def test_failed_writes_exit_nonzero_without_strict(tmp_path: Path, fake, monkeypatch) -> None:
    ins = write_file(tmp_path / "in" / "a.tfrecord", ["s0", "s1"]).parent
    real = process.pio.write_frame

    def full_disk(target, arrays):
        if target.name == "s1_30.npz":
            raise OSError(errno.ENOSPC, "No space left on device")
        real(target, arrays)

    monkeypatch.setattr(process.pio, "write_frame", full_disk)
    rc, rep = run(ins, tmp_path / "out")
    assert rc == 1 and rep["frames_failed"] == 1 and rep["frames_written"] == 3
    assert any("s1_30.npz" in e and "No space" in e for e in rep["errors"])


def test_resume_with_other_ego_stops_naming_the_difference(tmp_path: Path, fake, capsys) -> None:
    ins = write_file(tmp_path / "in" / "a.tfrecord", ["s0"]).parent
    out = tmp_path / "out"
    assert run(ins, out)[0] == 0
    assert run(ins, out, "--resume")[0] == 0  # same settings: fine
    with pytest.raises(SystemExit) as err:
        process.main(["--load_path", str(ins), "--save_path", str(out), "--resume", "--ego", "auto"])
    assert err.value.code == 2
    msg = capsys.readouterr().err
    assert "ego: 'sdc' -> 'auto'" in msg and "without --resume" in msg
    assert run(ins, out, "--ego", "auto")[0] == 0  # a fresh run with the new settings is allowed
    assert run(ins, out, "--resume", "--ego", "auto")[0] == 0


CHILD = r"""
import os, sys, time
from concurrent.futures import ProcessPoolExecutor
from dipp_til.workers import die_with_parent
pool = ProcessPoolExecutor(max_workers=1, initializer=die_with_parent)
print(pool.submit(os.getpid).result(), flush=True)
pool.submit(time.sleep, 600)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper counts as dead)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_killed_parent_takes_pool_workers_with_it(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True, env=env)
    try:
        worker = int(child.stdout.readline())
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and _alive(worker):
        time.sleep(0.05)
    if _alive(worker):
        os.kill(worker, signal.SIGKILL)
        pytest.fail(f"pool worker {worker} outlived its killed parent")
