"""`data users` against bad inputs: bad frames are named skips, a one-class split is an error,
a rerun replaces the whole set (never a mixture), a failed run leaves the old set intact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import users
from dipp_til.data.frame_factory import write_style_frames


def specs(turns: bool = True) -> list[dict]:
    straight = [dict(v0=5.0), dict(v0=8.0, accel=1.0), dict(v0=3.0, accel=2.0)]
    turn = [dict(v0=v, curvature=1 / 15, turn_length=23.6) for v in (6.0, 9.0)]
    return [{**s, "v0": s["v0"] + 0.1 * i} for i in range(2) for s in straight + (turn if turns else [])]


def argv(frames: Path, out: Path, *extra: str) -> list[str]:
    return ["--test_set", str(frames), "--save_path", str(out), "--frames_per_user", "2", "--num_users", "2",
            "--seed", "3", *extra]  # fmt: skip


def test_bad_frames_are_named_skips(tmp_path: Path) -> None:
    frames = tmp_path / "test"
    write_style_frames(frames, specs())
    good = sorted(frames.glob("*.npz"))
    with np.load(good[0]) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["gt_future_states"][0, 3, 0] = np.inf
    np.savez(frames / "zz_inf_20.npz", **arrays)
    (frames / "zz_zip_20.npz").write_bytes(b"PK\x05\x06" + bytes(18))
    out = tmp_path / "users"
    assert users.main(argv(frames, out)) == 0
    summary = json.loads((out / "user_expectations.json").read_text())
    assert summary["num_frames"] == len(good)
    assert sorted(Path(p).name for p in summary["frames_skipped"]) == ["zz_inf_20.npz", "zz_zip_20.npz"]
    assert "non-finite" in summary["frames_skipped"][str(frames / "zz_inf_20.npz")]


def test_one_class_split_is_an_error_and_writes_nothing(tmp_path: Path, caplog) -> None:
    frames = tmp_path / "test"
    write_style_frames(frames, specs(turns=False))
    out = tmp_path / "users"
    assert users.main(argv(frames, out)) == 1
    assert "class turn has 0 usable frames" in caplog.text
    assert not out.exists() and not list(tmp_path.glob(".users*"))


def test_rerun_replaces_the_whole_set(tmp_path: Path, monkeypatch) -> None:
    frames = tmp_path / "test"
    write_style_frames(frames, specs())
    out = tmp_path / "users"
    assert users.main(argv(frames, out, "--num_users", "3")) == 0
    assert (out / "straight_user3.npz").is_file()
    assert users.main(argv(frames, out)) == 0  # 2 users now: no user 3 left behind
    assert sorted(p.name for p in out.glob("*.npz")) == [f"{c}_user{u}.npz" for c in ("straight", "turn")
                                                         for u in (1, 2)]  # fmt: skip
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def dies(*args, **kwargs):
        raise KeyboardInterrupt  # killed while writing the new set

    monkeypatch.setattr(users, "write_tables", dies)
    with pytest.raises(KeyboardInterrupt):
        users.main(argv(frames, out, "--seed", "4"))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not list(tmp_path.glob(".users*"))


def test_folder_with_other_files_is_refused(tmp_path: Path) -> None:
    frames = tmp_path / "test"
    write_style_frames(frames, specs())
    with pytest.raises(SystemExit) as err:
        users.main(argv(frames, frames))  # would replace the frames themselves
    assert err.value.code == 2 and len(list(frames.glob("*.npz"))) == 10


@pytest.mark.parametrize("kind", ["garbage", "missing_key", "nan"])
def test_bad_user_set_is_a_message_naming_the_file(tmp_path: Path, kind: str) -> None:
    frames = tmp_path / "test"
    write_style_frames(frames, specs())
    out = tmp_path / "users"
    assert users.main(argv(frames, out)) == 0
    path = users.user_set_path(out, 1, 1)
    if kind == "garbage":
        path.write_bytes(b"PK\x03\x04" + bytes(30))
    else:
        with np.load(path) as d:
            arrays = {k: d[k] for k in d.files}
        if kind == "missing_key":
            arrays.pop("features")
        else:
            arrays["ego"][0, 0, 0] = np.nan
        np.savez(path, **arrays)
    with pytest.raises(users.UserSetError, match=str(path)):
        users.load_user_set(out, 1, 1)
