"""k-means users (README "Users"): exact nearest frames, determinism, planted clusters, CLI outputs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dipp_til.data import users
from dipp_til.data.frame_factory import write_style_frames
from dipp_til.types import FrameClass


def planted(seed: int = 0, per: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """3 tight clusters per class in 7-d feature space (efficiency means 0.03, 0.01, 0.02) + labels."""
    rng = np.random.default_rng(seed)
    means = np.zeros((3, 7))
    means[:, 0] = (0.0, 0.4, 0.8)
    means[:, 4] = (0.03, 0.01, 0.02)
    feats = np.concatenate([m + rng.normal(0, 0.01, (per, 7)) for m in means] * 2)
    classes = np.repeat([int(FrameClass.STRAIGHT), int(FrameClass.TURN)], 3 * per)
    return feats, classes


def test_nearest_frames_exact_against_brute_force():
    rng = np.random.default_rng(3)
    feats = rng.normal(size=(500, 7))
    center = rng.normal(size=7)
    idx, dist = users.nearest_frames(feats, center, 64)
    brute = sorted(range(500), key=lambda i: (float(np.sqrt(((feats[i] - center) ** 2).sum())), i))[:64]
    assert idx.tolist() == brute
    assert np.allclose(dist, np.linalg.norm(feats[idx] - center, axis=1)) and np.all(np.diff(dist) >= 0)
    assert len(users.nearest_frames(feats[:10], center, 64)[0]) == 10


def test_planted_clusters_recovered_and_ordered_by_efficiency():
    feats, classes = planted()
    sel = users.select_users(feats, classes, num_users=3, frames_per_user=30, seed=25)
    assert set(sel) == {int(FrameClass.STRAIGHT), int(FrameClass.TURN)}
    offset = {int(FrameClass.STRAIGHT): 0, int(FrameClass.TURN): 90}
    for c, per_user in sel.items():
        # efficiency order 0.01 (cluster 1), 0.02 (cluster 2), 0.03 (cluster 0)
        for user, cluster in zip(per_user, (1, 2, 0)):
            expected = set(range(offset[c] + 30 * cluster, offset[c] + 30 * cluster + 30))
            assert set(user["index"].tolist()) == expected
        assert [u["center"][4] for u in per_user] == sorted(u["center"][4] for u in per_user)


def test_selection_deterministic():
    feats, classes = planted(seed=1, per=40)
    a = users.select_users(feats, classes, 3, 16, seed=7)
    b = users.select_users(feats, classes, 3, 16, seed=7)
    for c in a:
        for ua, ub in zip(a[c], b[c]):
            assert np.array_equal(ua["index"], ub["index"]) and np.allclose(ua["center"], ub["center"])


def style_specs() -> list[dict]:
    """4 frames per (class, user), planted styles, plus 2 stationary frames."""
    straight = [dict(v0=5.0), dict(v0=8.0, accel=1.0), dict(v0=3.0, accel=2.0)]
    turn = [
        dict(v0=6.0, curvature=1 / 15, turn_length=23.6),
        dict(v0=9.0, curvature=1 / 15, turn_length=23.6),
        dict(v0=6.0, accel=1.5, curvature=-1 / 12, turn_length=18.8),
    ]
    specs = []
    for i in range(4):
        for s in straight + turn:
            specs.append({**s, "v0": s["v0"] + 0.1 * i})
    return specs + [dict(v0=0.0), dict(v0=0.0)]


def test_cli_writes_user_sets_tables_and_json(tmp_path):
    frames = tmp_path / "test"
    write_style_frames(frames, style_specs())
    out = tmp_path / "users"
    argv = ["--test_set", str(frames), "--save_path", str(out), "--frames_per_user", "4", "--seed", "3"]
    assert users.main(argv) == 0
    summary = json.loads((out / "user_expectations.json").read_text())
    assert summary["class_counts"] == {"stationary": 2, "straight": 12, "turn": 12}
    for c in ("straight", "turn"):
        effs = [summary["expectations"][c][str(u)][4] for u in (1, 2, 3)]
        assert effs == sorted(effs)
        groups = set()
        for u in (1, 2, 3):
            data = users.load_user_set(out, FrameClass[c.upper()], u)
            assert data["ego"].shape == (4, 20, 8) and data["map_lanes"].shape == (4, 11, 6, 100, 17)
            assert data["features"].shape == (4, 7) and len(data["frame_ids"]) == 4
            assert np.allclose(data["features"].mean(0), summary["expectations"][c][str(u)], atol=1e-6)
            # each user is one planted style: frame index mod 6 identifies the style
            styles = {int(str(f)[5:9]) % 6 for f in data["frame_ids"]}
            assert len(styles) == 1
            groups |= styles
        assert len(groups) == 3
    rows = list(csv.reader(open(out / "user_expectations.csv")))
    assert rows[0][:3] == ["Behaviour", "User", "Acc(lat)"] and len(rows) == 7
    md = (out / "user_expectations.md").read_text()
    assert "| straight | U1 |" in md and "0.03089" in md  # ours + the paper's table
    # deterministic: a second run writes the same selection
    out2 = tmp_path / "users2"
    assert users.main(argv[:3] + [str(out2)] + argv[4:]) == 0
    assert (
        json.loads((out2 / "user_expectations.json").read_text())["expectations"] == summary["expectations"]
    )


def test_cli_rejects_missing_folder(tmp_path):
    with pytest.raises(SystemExit) as exc:
        users.main(["--test_set", str(tmp_path / "nope"), "--save_path", str(tmp_path / "o")])
    assert exc.value.code == 2 and not (tmp_path / "o").exists()
