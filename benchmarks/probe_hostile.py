"""Hostile-input probe of the data / training commands: one outcome per case, counts per outcome.

Run it against any checkout (only APIs that exist before and after the hardening are used), e.g. the code of
`main` unpacked with `git archive main | tar -x -C /tmp/main_code`:

    PYTHONPATH=/tmp/main_code python benchmarks/probe_hostile.py --code /tmp/main_code --out /tmp/before.json
    PYTHONPATH=$PWD          python benchmarks/probe_hostile.py --code $PWD           --out /tmp/after.json
    python benchmarks/probe_hostile.py --table /tmp/before.json /tmp/after.json

Outcomes: `handled` (counted skip / clean refusal / correct result), `wrong` (a wrong result reported as
success: escaped write, stale or NaN result, rc 0 where an error was due), `crash` (raw traceback / an
undeclared exception type), `hang` (past its time limit), `oom-risk` (memory far beyond the input).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np

CASES: list = []


def case(group: str):
    def register(fn):
        CASES.append((group, fn.__name__, fn))
        return fn

    return register


def run_cli(
    code: Path, args: list[str], timeout: float = 300, cwd: Path | None = None
) -> tuple[int | None, str, float]:
    """(rc or None on timeout, stderr tail, peak RSS MiB of the child)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    try:
        p = subprocess.run(
            [sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd or code
        )
    except subprocess.TimeoutExpired:
        return None, "timeout", 0.0
    peak = max(before, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
    return p.returncode, p.stderr or "", peak


def synth_scenarios(n: int, duration: float = 9.1):
    from dipp_til.data.synth.convert import to_proto
    from dipp_til.data.synth.scenario import generate

    return [to_proto(generate(11, i, duration)) for i in range(n)]


# --- TFRecord reader ------------------------------------------------------------------------------


@case("tfrecord")
def resync_16mib_garbage(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data.tfrecord import encode_record, scan_records

    path = tmp / "g.tfrecord"
    garbage = np.random.default_rng(0).integers(0, 256, 16 << 20, dtype=np.uint8).tobytes()
    path.write_bytes(encode_record(b"a") + b"\x01" + garbage + encode_record(b"b"))
    t = time.perf_counter()
    good = [x for _, x in scan_records(path) if isinstance(x, bytes)]
    dt = time.perf_counter() - t
    ok = good == [b"a", b"b"]
    return ("handled" if ok and dt < 5 else "hang" if ok else "wrong"), f"{16 / dt:.1f} MiB/s, {dt:.2f} s"


@case("tfrecord")
def crafted_length_valid_crc(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data.tfrecord import encode_record, masked_crc32c, scan_records

    raw = struct.pack("<Q", 10**12)
    path = tmp / "c.tfrecord"
    path.write_bytes(
        encode_record(b"r0")
        + raw
        + struct.pack("<I", masked_crc32c(raw))
        + b"x" * 8
        + encode_record(b"r1")
        + encode_record(b"r2")
    )
    good = [x for _, x in scan_records(path) if isinstance(x, bytes)]
    return ("handled" if good == [b"r0", b"r1", b"r2"] else "wrong"), f"intact records read: {len(good)}/3"


# --- process ---------------------------------------------------------------------------------------


def _write(path: Path, scenarios) -> None:
    from dipp_til.data.womd import write_scenarios

    write_scenarios(path, scenarios)


@case("process")
def scenario_id_dotdot(tmp: Path, code: Path) -> tuple[str, str]:
    sc = synth_scenarios(1)[0]
    sc.scenario_id = "../escaped_dotdot"
    _write(tmp / "in" / "a.tfrecord", [sc])
    save = tmp / "deep" / "out"
    rc, err, _ = run_cli(
        code,
        [
            "-m",
            "dipp_til.data",
            "process",
            "--load_path",
            str(tmp / "in"),
            "--save_path",
            str(save),
            "--workers",
            "1",
        ],
    )
    escaped = list((tmp / "deep").glob("escaped_dotdot*"))
    return ("wrong" if escaped else "handled"), f"rc {rc}, {len(escaped)} files outside --save_path"


@case("process")
def scenario_id_absolute(tmp: Path, code: Path) -> tuple[str, str]:
    sc = synth_scenarios(1)[0]
    target = tmp / "abs_target"
    target.mkdir()
    sc.scenario_id = str(target / "escaped_abs")
    _write(tmp / "in" / "a.tfrecord", [sc])
    rc, err, _ = run_cli(
        code,
        [
            "-m",
            "dipp_til.data",
            "process",
            "--load_path",
            str(tmp / "in"),
            "--save_path",
            str(tmp / "out"),
            "--workers",
            "1",
        ],
    )
    escaped = list(target.glob("escaped_abs*"))
    return ("wrong" if escaped else "handled"), f"rc {rc}, {len(escaped)} files outside --save_path"


@case("process")
def long_track_auto_ego(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data import schema

    track = schema.Track(id=1, object_type=1, states=[schema.ObjectState(valid=False)] * 200_000)
    big = schema.Scenario(
        scenario_id="big",
        sdc_track_index=0,
        tracks=[track, *[schema.Track(id=i + 2, object_type=1) for i in range(400)]],
    )
    _write(tmp / "in" / "a.tfrecord", [big, *synth_scenarios(1)])
    size_kb = (tmp / "in" / "a.tfrecord").stat().st_size / 1024
    rc, err, peak = run_cli(
        code,
        [
            "-m",
            "dipp_til.data",
            "process",
            "--load_path",
            str(tmp / "in"),
            "--save_path",
            str(tmp / "out"),
            "--workers",
            "1",
            "--ego",
            "auto",
        ],
    )
    outcome = "hang" if rc is None else "oom-risk" if peak > 700 else "handled"
    return outcome, f"rc {rc}, record file {size_kb:.0f} KB, peak RSS {peak:.0f} MiB"


@case("process")
def planted_temp_symlink(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data import process_io as pio
    from dipp_til.types import FRAME_SHAPES

    out = tmp / "out"
    out.mkdir()
    victim = tmp / "victim.txt"
    victim.write_bytes(b"precious")
    (out / f".f_20.npz.{pio._HOST}.{os.getpid()}.tmp").symlink_to(victim)
    try:
        pio.write_frame(out / "f_20.npz", {k: np.zeros(s, np.float32) for k, s in FRAME_SHAPES.items()})
    except OSError as exc:
        return "handled", f"refused: {type(exc).__name__}"
    return ("handled" if victim.read_bytes() == b"precious" else "wrong"), (
        "victim intact" if victim.read_bytes() == b"precious" else "victim overwritten through the link"
    )


@case("process")
def disk_full_without_strict(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data import process

    _write(tmp / "in" / "a.tfrecord", synth_scenarios(1))
    calls = []
    real = process.pio.write_frame

    def full(target, arrays):
        calls.append(target)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(target, arrays)

    process.pio.write_frame = full
    try:
        rc = process.main(["--load_path", str(tmp / "in"), "--save_path", str(tmp / "out"), "--workers", "1"])
    finally:
        process.pio.write_frame = real
    return ("handled" if rc != 0 else "wrong"), f"rc {rc} with {max(0, len(calls) - 1)} failed writes"


@case("process")
def resume_after_ego_change(tmp: Path, code: Path) -> tuple[str, str]:
    sc = synth_scenarios(1)[0]
    _write(tmp / "in" / "a.tfrecord", [sc])
    base = [
        "-m",
        "dipp_til.data",
        "process",
        "--load_path",
        str(tmp / "in"),
        "--save_path",
        str(tmp / "out"),
        "--workers",
        "1",
    ]
    run_cli(code, base)
    (frame,) = sorted((tmp / "out").glob("*.npz"))[:1] or [None]
    if frame is None:
        return "handled", "no frame to go stale"
    stamp = frame.stat().st_mtime_ns
    rc, err, _ = run_cli(code, [*base, "--resume", "--ego", "auto"])
    kept = frame.exists() and frame.stat().st_mtime_ns == stamp
    return ("wrong" if rc == 0 and kept else "handled"), f"rc {rc}, old frames {'kept' if kept else 'redone'}"


@case("process")
def killed_parent_workers(tmp: Path, code: Path) -> tuple[str, str]:
    for k in range(2):
        _write(tmp / "in" / f"{k}.tfrecord", synth_scenarios(3, duration=20.0))
    env = {**os.environ, "PYTHONPATH": str(code)}
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dipp_til.data",
            "process",
            "--load_path",
            str(tmp / "in"),
            "--save_path",
            str(tmp / "out"),
            "--workers",
            "2",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    kids: list[int] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(kids) < 2 and p.poll() is None:
        time.sleep(0.2)
        kids = _children(p.pid)
    p.send_signal(signal.SIGKILL)
    p.wait()
    time.sleep(3)
    alive = [k for k in kids if _alive(k)]
    for k in alive:
        os.kill(k, signal.SIGKILL)
    return (
        "wrong" if alive else "handled"
    ), f"{len(alive)} of {len(kids)} workers outlived the killed parent"


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


# --- frames ----------------------------------------------------------------------------------------


def _frame(seed: int = 0) -> dict:
    from dipp_til.types import FRAME_SHAPES

    rng = np.random.default_rng(seed)
    return {k: rng.standard_normal(s).astype(np.float32) for k, s in FRAME_SHAPES.items()}


def _load_outcome(path: Path) -> tuple[str, str]:
    from dipp_til.data.dataset import FrameLoadError, load_frame

    try:
        load_frame(path)
    except FrameLoadError as exc:
        return "handled", f"FrameLoadError: {str(exc.reason)[:60]}"
    except Exception as exc:  # noqa: BLE001 - the probe records undeclared exception types
        return "crash", f"raw {type(exc).__name__}"
    return "wrong", "loaded as a valid frame"


@case("frames")
def nan_frame(tmp: Path, code: Path) -> tuple[str, str]:
    f = _frame()
    f["ego"][3, 1] = np.nan
    np.savez_compressed(tmp / "n.npz", **f)
    return _load_outcome(tmp / "n.npz")


@case("frames")
def inf_frame(tmp: Path, code: Path) -> tuple[str, str]:
    f = _frame()
    f["gt_future_states"][0, 0, 0] = np.inf
    np.savez_compressed(tmp / "i.npz", **f)
    return _load_outcome(tmp / "i.npz")


@case("frames")
def corrupt_deflate(tmp: Path, code: Path) -> tuple[str, str]:
    np.savez_compressed(tmp / "z.npz", **_frame())
    data = bytearray((tmp / "z.npz").read_bytes())
    data[300:340] = bytes(b ^ 0x5A for b in data[300:340])
    (tmp / "z.npz").write_bytes(bytes(data))
    return _load_outcome(tmp / "z.npz")


@case("frames")
def not_a_zip(tmp: Path, code: Path) -> tuple[str, str]:
    (tmp / "g.npz").write_bytes(b"PK\x03\x04" + bytes(100))
    return _load_outcome(tmp / "g.npz")


@case("frames")
def decompression_bomb(tmp: Path, code: Path) -> tuple[str, str]:
    """A few-MB frame whose map_lanes member declares (and inflates to) a 1 GiB array: peak memory of
    loading it (the shape is wrong, so it must be refused, ideally before decompressing)."""
    path = tmp / "bomb.npz"
    shape = f"({(1 << 30) // 4},)"
    header = (
        b"\x93NUMPY\x01\x00"
        + b"v\x00"
        + (f"{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}".ljust(117) + "\n").encode()
    )
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for k, v in _frame().items():
            if k != "map_lanes":
                zf.writestr(f"{k}.npy", _npy(v))
        with zf.open("map_lanes.npy", "w", force_zip64=True) as fh:
            fh.write(header)
            chunk = bytes(64 << 20)
            for _ in range(16):
                fh.write(chunk)
    script = (
        "import sys, resource; from dipp_til.data.dataset import load_frame\n"
        "try:\n    load_frame(sys.argv[1])\nexcept Exception as e:\n    print(type(e).__name__)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)"
    )
    env = {**os.environ, "PYTHONPATH": str(code)}
    p = subprocess.run(
        [sys.executable, "-c", script, str(path)], capture_output=True, text=True, env=env, timeout=300
    )
    lines = p.stdout.split()
    peak = int(lines[-1]) if lines and lines[-1].isdigit() else -1
    mb = path.stat().st_size / 2**20
    refused = lines[:1] == ["FrameLoadError"]
    outcome = "oom-risk" if peak > 700 else "handled" if refused else "wrong"
    return outcome, f"{mb:.1f} MB file -> peak RSS {peak} MiB, {lines[0] if refused else 'no error'}"


def _npy(arr: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


# --- training / configs / checkpoints / users ------------------------------------------------------


def _config_case(cls_name: str, **kw) -> tuple[str, str]:
    import dipp_til.config as config

    try:
        getattr(config, cls_name)(**kw)
    except ValueError as exc:
        return "handled", f"refused: {str(exc)[:60]}"
    return "wrong", "accepted"


for _cls, _kw in [
    ("TrainConfig", {"learning_rate": float("inf")}),
    ("TrainConfig", {"learning_rate": float("nan")}),
    ("TrainConfig", {"scheduler_gamma": -1.0}),
    ("TrainConfig", {"scheduler_step": 0}),
    ("FinetuneConfig", {"alpha": float("nan")}),
    ("FinetuneConfig", {"alpha": float("inf")}),
    ("FinetuneConfig", {"lr": float("inf")}),
]:

    def _make(c=_cls, k=_kw):
        def fn(tmp: Path, code: Path) -> tuple[str, str]:
            return _config_case(c, **k)

        fn.__name__ = f"{c}_{'_'.join(f'{a}={b}' for a, b in k.items())}"
        return fn

    case("options")(_make())


@case("checkpoint")
def save_non_finite_weights(tmp: Path, code: Path) -> tuple[str, str]:
    import torch

    from dipp_til.learning.checkpoint import build_state, save_checkpoint

    net = torch.nn.Linear(3, 3)
    with torch.no_grad():
        net.weight[0, 0] = float("inf")
    try:
        save_checkpoint(tmp / "m.pth", build_state(net))
    except ValueError as exc:
        return "handled", f"refused: {type(exc).__name__}"
    return "wrong", "saved a checkpoint with non-finite weights"


@case("training")
def pretrain_one_nan_validation_frame(tmp: Path, code: Path) -> tuple[str, str]:
    from dipp_til.data.frame_factory import write_tiny_frames

    write_tiny_frames(tmp / "train", 3, seed=0)
    files = write_tiny_frames(tmp / "valid", 3, seed=1)
    with np.load(files[0]) as d:
        bad = {k: d[k] for k in d.files}
    bad["ego"][5, 0] = np.nan
    np.savez(tmp / "valid" / "zz_nan_20.npz", **bad)
    rc, err, _ = run_cli(
        code,
        [
            "train_pretrain.py",
            "--name",
            "r",
            "--log_dir",
            str(tmp / "logs"),
            "--train_set",
            str(tmp / "train"),
            "--valid_set",
            str(tmp / "valid"),
            "--model_config",
            "small",
            "--num_workers",
            "0",
            "--train_epochs",
            "1",
            "--pretrain_epochs",
            "0",
            "--batch_size",
            "2",
            "--max_steps_per_epoch",
            "1",
        ],
    )
    names = sorted(p.name for p in (tmp / "logs").rglob("*.pth"))
    nan = any("nan" in n for n in names)
    return ("wrong" if nan else "handled" if rc == 0 else "crash"), f"rc {rc}, checkpoints {names}"


def _style_frames(tmp: Path, code: Path, turns: bool) -> Path:
    from dipp_til.data.frame_factory import write_style_frames

    straight = [dict(v0=5.0), dict(v0=8.0, accel=1.0), dict(v0=3.0, accel=2.0)]
    turn = [dict(v0=v, curvature=1 / 15, turn_length=23.6) for v in (6.0, 9.0, 4.0)]
    specs = [{**s, "v0": s["v0"] + 0.1 * i} for i in range(2) for s in straight + (turn if turns else [])]
    write_style_frames(tmp / "test", specs)
    return tmp / "test"


def _users_argv(frames: Path, tmp: Path) -> list[str]:
    """`python -m dipp_til.data users` on `frames`, 2 frames per user, sets under tmp/u."""
    users = ["-m", "dipp_til.data", "users", "--frames_per_user", "2"]
    return [*users, "--test_set", str(frames), "--save_path", str(tmp / "u")]


@case("users")
def users_one_class_split(tmp: Path, code: Path) -> tuple[str, str]:
    frames = _style_frames(tmp, code, turns=False)
    rc, err, _ = run_cli(code, _users_argv(frames, tmp))
    return ("wrong" if rc == 0 else "handled"), f"rc {rc}"


@case("users")
def users_rerun_fewer_users(tmp: Path, code: Path) -> tuple[str, str]:
    frames = _style_frames(tmp, code, turns=True)
    base = _users_argv(frames, tmp)
    run_cli(code, [*base, "--num_users", "3"])
    rc, err, _ = run_cli(code, [*base, "--num_users", "2"])
    left = sorted(p.name for p in (tmp / "u").glob("*user3.npz"))
    return ("wrong" if left else "handled"), f"rc {rc}, stale sets left: {left}"


@case("users")
def users_corrupt_frame(tmp: Path, code: Path) -> tuple[str, str]:
    frames = _style_frames(tmp, code, turns=True)
    (frames / "zz_bad_20.npz").write_bytes(b"PK\x03\x04" + bytes(64))
    rc, err, _ = run_cli(code, [*_users_argv(frames, tmp), "--num_users", "2"])
    crashed = "Traceback" in err
    return (
        "crash" if crashed else "handled" if rc == 0 else "wrong"
    ), f"rc {rc}{', traceback' if crashed else ''}"


def run_all(code: Path, only: list[str] | None = None) -> list[dict]:
    results = []
    for group, name, fn in CASES:
        if only and name not in only:
            continue
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            try:
                outcome, detail = fn(Path(d), code)
            except Exception as exc:  # noqa: BLE001 - an escaping exception is itself an outcome
                outcome, detail = "crash", f"{type(exc).__name__}: {str(exc)[:80]}"
            results.append(
                {
                    "group": group,
                    "case": name,
                    "outcome": outcome,
                    "detail": detail,
                    "seconds": round(time.perf_counter() - t, 2),
                }
            )
        print(f"{group:10s} {name:45s} {results[-1]['outcome']:9s} {detail}", flush=True)
    return results


def table(before: list[dict], after: list[dict]) -> str:
    rows = ["| group | case | before | after |", "|---|---|---|---|"]
    b = {(r["group"], r["case"]): r for r in before}
    for r in after:
        old = b.get((r["group"], r["case"]))
        rows.append(
            f"| {r['group']} | {r['case']} | {old['outcome'] + ': ' + old['detail'] if old else '-'} | "
            f"{r['outcome']}: {r['detail']} |"
        )
    for name, res in (("before", before), ("after", after)):
        rows.append("")
        rows.append(
            f"{name}: " + ", ".join(f"{k} {v}" for k, v in sorted(Counter(r["outcome"] for r in res).items()))
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--code", type=Path, default=Path(__file__).resolve().parents[1])
    p.add_argument("--out", type=Path)
    p.add_argument("--table", type=Path, nargs=2, metavar=("BEFORE", "AFTER"))
    p.add_argument("--only", nargs="*", help="run only these cases")
    a = p.parse_args(argv)
    if a.table:
        print(table(*(json.loads(x.read_text()) for x in a.table)))
        return 0
    results = run_all(a.code.resolve(), a.only)
    if a.out:
        a.out.write_text(json.dumps(results, indent=1))
    print(dict(Counter(r["outcome"] for r in results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
