"""FinetuneConfig.snapshot_steps: a snapshot after n steps equals the final checkpoint of a run of n steps."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dipp_til.config import FinetuneConfig, ModelConfig
from dipp_til.data import users
from dipp_til.data.frame_factory import write_style_frames
from dipp_til.learning.checkpoint import build_state, load_checkpoint, save_checkpoint
from dipp_til.learning.finetune import run_finetuning, snapshot_path
from dipp_til.model.predictor import DIPPPredictor

TINY = ModelConfig(width=16, lane_hidden=16, heads=2, mode_heads=2, ffn=32)


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("snapshots")
    expert = [dict(v0=7.0 + 0.4 * i, accel=0.2) for i in range(4)]
    expert += [dict(v0=6.0 + 0.4 * i, curvature=1 / 20, turn_length=31.4) for i in range(4)]
    write_style_frames(root / "train", expert, prefix="train")
    styles = [dict(v0=3.0, accel=2.0), dict(v0=9.0, curvature=1 / 15, turn_length=23.6)]
    write_style_frames(root / "test", [{**s, "v0": s["v0"] + 0.1 * i} for i in range(4) for s in styles])
    argv = ["--test_set", str(root / "test"), "--save_path", str(root / "users"), "--frames_per_user", "2"]
    assert users.main([*argv, "--num_users", "1"]) == 0
    torch.manual_seed(0)
    save_checkpoint(root / "pre.pth", build_state(DIPPPredictor(TINY), config={"model": TINY.to_dict()}))
    return root


def _cfg(ws: Path, out: Path, structure: str, **changes) -> FinetuneConfig:
    update = "nn_cf" if structure == "nn_cf" else "nn"
    paths = dict(pretrained=str(ws / "pre.pth"), train_set=str(ws / "train"), users=str(ws / "users"))
    sizes = dict(user="1", num_users=1, batch_size=4, lr=1e-3, cf_lr=1e-2)
    return FinetuneConfig(**paths, **sizes, structure=structure, update=update, out=str(out), **changes)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    state = load_checkpoint(path)
    return {**state["model"], "cost_weights": state["cost_weights"]}


@pytest.mark.parametrize("structure", ["nn", "nn_cf"])
def test_snapshot_equals_a_shorter_run(ws, tmp_path, structure):
    long = run_finetuning(_cfg(ws, tmp_path / "long", structure, steps=2, snapshot_steps=(1,)), False)
    for n in (1,):
        short = run_finetuning(_cfg(ws, tmp_path / f"short{n}", structure, steps=n), False)
        for final in short:
            snap = snapshot_path(tmp_path / "long", final.stem, n)
            a, b = _weights(snap), _weights(final)
            assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), (structure, n, final)
            sa, sb = load_checkpoint(snap), load_checkpoint(final)
            assert sa["config"] == {**sb["config"], "out": sa["config"]["out"]} and sa["step"] == n
    one, three = _weights(snapshot_path(tmp_path / "long", "user1_rep0", 1)), _weights(long[0])
    assert any(not torch.equal(one[k], three[k]) for k in one)  # the steps moved the weights
    if structure == "nn_cf":
        assert not torch.equal(one["cost_weights"], three["cost_weights"])
    # rerun: final + snapshots reused; a missing snapshot makes that (user, repeat) train again, same result
    snap = snapshot_path(tmp_path / "long", "user1_rep0", 1)
    before = _weights(snap)
    snap.unlink()
    run_finetuning(_cfg(ws, tmp_path / "long", structure, steps=2, snapshot_steps=(1,)), False)
    after = _weights(snap)
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_snapshot_steps_validated(ws, tmp_path):
    for bad in ((0,), (3,), (5,)):
        with pytest.raises(ValueError, match="snapshot_steps"):
            _cfg(ws, tmp_path, "nn", steps=3, snapshot_steps=bad)
    assert _cfg(ws, tmp_path, "nn", steps=3, snapshot_steps=[2, 1, 2]).snapshot_steps == (1, 2)
