"""`users` options for upstream PP-TIL's choices (README deviations): each changes what it names."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.cluster import KMeans

from dipp_til.data import users
from dipp_til.types import FrameClass


def planted(sizes: tuple[int, int, int] = (30, 30, 30), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Straight and turn frames: 3 tight clusters each (feature 0 at 0, 0.4, 0.8; efficiency 0.03, 0.01,
    0.02), cluster i with sizes[i] frames."""
    rng = np.random.default_rng(seed)
    means = np.zeros((3, 7))
    means[:, 0] = (0.0, 0.4, 0.8)
    means[:, 4] = (0.03, 0.01, 0.02)
    block = np.concatenate([m + rng.normal(0, 0.01, (n, 7)) for m, n in zip(means, sizes)])
    feats = np.concatenate([block, block + rng.normal(0, 0.001, block.shape)])
    classes = np.repeat([int(FrameClass.STRAIGHT), int(FrameClass.TURN)], len(block))
    return feats, classes


def test_user_order_cluster_keeps_the_kmeans_label_order():
    feats, classes = planted()
    rows = np.flatnonzero(classes == int(FrameClass.STRAIGHT))
    km = KMeans(n_clusters=3, init="k-means++", n_init=10, tol=1e-4, max_iter=300, random_state=25)
    labels_order = km.fit(feats[rows]).cluster_centers_
    ours = users.kmeans_centers(feats[rows], 3, seed=25)
    upstream = users.kmeans_centers(feats[rows], 3, seed=25, user_order="cluster")
    np.testing.assert_allclose(upstream, labels_order)
    assert list(ours[:, 4]) == sorted(ours[:, 4])  # ours: ascending efficiency
    assert not np.allclose(upstream, ours)  # the label order differs here, so the option changes user ids
    assert sorted(map(tuple, upstream.round(12))) == sorted(map(tuple, ours.round(12)))  # same centres
    sel = users.select_users(feats, classes, 3, 30, seed=25, user_order="cluster")
    for user, center in zip(sel[int(FrameClass.STRAIGHT)], upstream):
        np.testing.assert_allclose(user["center"], center)


def test_nearest_from_cluster_keeps_each_set_inside_its_cluster():
    feats, classes = planted(sizes=(30, 5, 30))  # the efficiency-0.01 cluster (user 1) has 5 frames
    straight = int(FrameClass.STRAIGHT)
    small = set(range(30, 35))
    ours = users.select_users(feats, classes, 3, 10, seed=25)[straight][0]
    upstream = users.select_users(feats, classes, 3, 10, seed=25, nearest_from="cluster")[straight][0]
    assert len(ours["index"]) == 10 and small < set(ours["index"].tolist())  # 5 taken from a neighbour
    assert set(upstream["index"].tolist()) == small  # only its own 5 frames
    assert np.all(np.diff(upstream["distance"]) >= 0)
    for other in users.select_users(feats, classes, 3, 10, seed=25, nearest_from="cluster")[straight][1:]:
        assert len(other["index"]) == 10 and not small & set(other["index"].tolist())


def test_sample_first_takes_the_first_files_in_order():
    files = [Path(f"f{i:03d}_20.npz") for i in range(50)]
    assert users.sample_files(files, 10, seed=25, sample="first") == files[:10]
    ours = users.sample_files(files, 10, seed=25)
    assert len(ours) == 10 and ours == sorted(ours) and ours != files[:10]  # seeded random, in file order
    assert ours == users.sample_files(files, 10, seed=25)
    assert users.sample_files(files[:5], 10, seed=25) == users.sample_files(files[:5], 10, 25, "first")
    with pytest.raises(ValueError, match="sample"):
        users.sample_files(files, 10, seed=25, sample="last")


def test_cli_records_the_upstream_choices(tmp_path, monkeypatch):
    feats, classes = planted(sizes=(4, 4, 4))
    files = [tmp_path / "test" / f"s{i:03d}_20.npz" for i in range(len(feats))]
    (tmp_path / "test").mkdir()
    monkeypatch.setattr(users, "list_frames", lambda _: files)
    seen: dict[str, list[Path]] = {}

    def fake_features(chosen, **_):
        seen["files"] = list(chosen)
        index = [files.index(f) for f in chosen]
        return feats[index], classes[index]

    monkeypatch.setattr(users, "frame_features", fake_features)
    monkeypatch.setattr(users, "write_user_set", lambda *a: None)
    argv = ["--test_set", str(tmp_path / "test"), "--save_path", str(tmp_path / "users"), "--dataset_size",
            "20", "--frames_per_user", "2", "--sample", "first", "--user_order", "cluster",
            "--nearest_from", "cluster"]  # fmt: skip
    assert users.main(argv) == 0
    assert seen["files"] == files[:20]
    summary = json.loads((tmp_path / "users" / users.EXPECTATIONS_JSON).read_text())
    assert (summary["sample"], summary["user_order"], summary["nearest_from"]) == (
        "first",
        "cluster",
        "cluster",
    )
    assert users.main(argv[:-6]) == 0  # defaults: ours
    summary = json.loads((tmp_path / "users" / users.EXPECTATIONS_JSON).read_text())
    assert (summary["sample"], summary["user_order"], summary["nearest_from"]) == (
        "random",
        "efficiency",
        "class",
    )
    assert seen["files"] != files[:20]
