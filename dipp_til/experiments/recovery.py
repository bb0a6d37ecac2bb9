"""How well the k-means users recover the synthetic drivers' latent ego profiles (synth_manifest.json).

Per style class, every test-split frame of that class is given to the user whose k-means centre (stored in
the user sets) is nearest in the 7 ground-truth features — the k-means partition — and compared with the
latent profile of its scenario (frames are `{scenario_id}_{t}`): adjusted Rand index and purity (share of
frames in their cluster's majority profile), each with a seeded 95 % bootstrap interval over frames, the
contingency table, and the profile make-up of each user set (the frames fine-tuning sees).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score

from dipp_til.data.dataset import list_frames
from dipp_til.data.users import class_name, frame_features, load_user_set
from dipp_til.experiments.stats import Estimate
from dipp_til.style import STYLE_CLASSES


def scenario_of(frame_id: str) -> str:
    """`{scenario_id}_{t}` → scenario_id."""
    return frame_id.rsplit("_", 1)[0]


def load_profiles(manifest: str | Path) -> dict[str, str]:
    """{scenario_id: ego profile} from a synth manifest."""
    entries = json.loads(Path(manifest).read_text())["entries"]
    return {e["scenario_id"]: e["ego_profile"] for e in entries}


def purity(labels: np.ndarray, clusters: np.ndarray) -> float:
    """Σ over clusters of the majority label's count, over all items."""
    if len(labels) == 0:
        return float("nan")
    total = 0
    for c in np.unique(clusters):
        total += Counter(labels[clusters == c].tolist()).most_common(1)[0][1]
    return total / len(labels)


def _interval(fn, labels: np.ndarray, clusters: np.ndarray, replicates: int, rng) -> Estimate:
    point = fn(labels, clusters)
    boot = []
    for _ in range(replicates):
        i = rng.integers(0, len(labels), len(labels))
        boot.append(fn(labels[i], clusters[i]))
    low, high = np.percentile(boot, [2.5, 97.5]) if boot else (np.nan, np.nan)
    return Estimate(float(point), float(low), float(high), 1, len(labels))


def user_recovery(
    users_dir: str | Path,
    test_set: str | Path,
    manifest: str | Path,
    num_users: int,
    replicates: int = 200,
    seed: int = 0,
    progress: bool = False,
) -> dict:
    """{class: {frames, ari, purity (Estimate tuples), contingency {user: {profile: n}}, user_sets {...}}}."""
    profiles = load_profiles(manifest)
    files = list_frames(test_set)
    features, classes = frame_features(files, progress=progress)
    labels_all = np.array([profiles.get(scenario_of(f.stem), "?") for f in files], dtype=object)
    rng = np.random.default_rng(seed)
    out = {}
    for c in STYLE_CLASSES:
        sets = [load_user_set(users_dir, c, u) for u in range(1, num_users + 1)]
        centers = np.stack([s["center"] for s in sets])
        rows = np.flatnonzero(classes == int(c))
        dist = np.linalg.norm(features[rows][:, None] - centers[None], axis=2)
        users = dist.argmin(axis=1) + 1
        labels = labels_all[rows]
        contingency = {
            int(u): dict(sorted(Counter(labels[users == u].tolist()).items()))
            for u in range(1, num_users + 1)
        }
        user_sets = {
            u: dict(sorted(Counter(profiles.get(scenario_of(str(f)), "?") for f in s["frame_ids"]).items()))
            for u, s in enumerate(sets, start=1)
        }
        out[class_name(c)] = {
            "frames": int(len(rows)),
            "ari": _interval(adjusted_rand_score, labels, users, replicates, rng)._asdict(),
            "purity": _interval(purity, labels, users, replicates, rng)._asdict(),
            "contingency": contingency,
            "user_sets": user_sets,
        }
    return out


def recovery_markdown(result: dict) -> str:
    """A short Markdown report of `user_recovery`'s result."""
    lines = [
        "### Do the k-means users recover the synthetic drivers' latent profiles?",
        "",
        "| class | frames | adjusted Rand index [95 % CI] | purity [95 % CI] | user-set profiles |",
        "|---|---|---|---|---|",
    ]
    for cls, r in result.items():
        sets = "; ".join(
            f"U{u}: " + ", ".join(f"{p} {n}" for p, n in counts.items())
            for u, counts in r["user_sets"].items()
        )
        ari, pur = Estimate(**r["ari"]), Estimate(**r["purity"])
        lines.append(f"| {cls} | {r['frames']} | {ari.fmt(3)} | {pur.fmt(3)} | {sets} |")
    lines += [
        "",
        "ARI 0 = chance, 1 = the profiles exactly; purity ≈ 1/3 is chance for three equal profiles.",
    ]
    return "\n".join(lines) + "\n"
