"""Checkpoints: round trip, atomic writes, format and cost-term validation, RNG restore."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from dipp_til.config import DEFAULT_COST_TERMS
from dipp_til.learning import checkpoint as ckpt

TERMS = list(DEFAULT_COST_TERMS)


def _trained():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.StepLR(opt, 1, 0.5)
    for _ in range(3):
        opt.zero_grad()
        model(torch.randn(5, 4)).pow(2).sum().backward()
        opt.step()
        sched.step()
    return model, opt, sched


def test_round_trip_restores_model_optimizer_scheduler(tmp_path):
    model, opt, sched = _trained()
    state = ckpt.build_state(
        model,
        opt,
        sched,
        config={"name": "x", "model": {"width": 8}},
        epoch=3,
        step=3,
        metrics={"val-planningADE": 0.5},
        cost_terms=TERMS,
    )
    path = ckpt.save_checkpoint(tmp_path / "sub" / "model_3_0.5000.pth", state)
    loaded = ckpt.load_checkpoint(path, cost_terms=TERMS)
    assert loaded["epoch"] == 3 and loaded["metrics"] == {"val-planningADE": 0.5}
    assert loaded["version"] and loaded["config"]["model"] == {"width": 8}
    model2, opt2, sched2 = _trained()
    torch.nn.init.zeros_(model2[0].weight)
    model2.load_state_dict(loaded["model"])
    opt2.load_state_dict(loaded["optimizer"])
    sched2.load_state_dict(loaded["scheduler"])
    x = torch.randn(3, 4)
    torch.testing.assert_close(model2(x), model(x))
    assert sched2.get_last_lr() == sched.get_last_lr()
    assert opt2.state_dict()["state"][0]["step"] == opt.state_dict()["state"][0]["step"]


def test_failed_save_keeps_previous_file_and_leaves_no_temp(tmp_path, monkeypatch):
    model, opt, sched = _trained()
    path = tmp_path / "model.pth"
    ckpt.save_checkpoint(path, ckpt.build_state(model, epoch=1))

    def broken_save(obj, fh):
        fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(path, ckpt.build_state(model, epoch=2))
    monkeypatch.undo()
    assert ckpt.load_checkpoint(path)["epoch"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pth"]


def test_different_cost_terms_refuse_to_load(tmp_path):
    model, _, _ = _trained()
    path = ckpt.save_checkpoint(tmp_path / "m.pth", ckpt.build_state(model, cost_terms=TERMS))
    other = [t for t in TERMS if t != "jerk"] + ["my_comfort"]
    with pytest.raises(ckpt.CheckpointError, match="jerk"):
        ckpt.load_checkpoint(path, cost_terms=other)
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load_checkpoint(path, cost_terms=list(reversed(TERMS)))  # order is part of the contract


def test_foreign_or_missing_files_are_rejected(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "foreign.pth")
    with pytest.raises(ckpt.CheckpointError, match="not a dipp_til checkpoint"):
        ckpt.load_checkpoint(tmp_path / "foreign.pth")
    (tmp_path / "garbage.pth").write_bytes(b"not a zip")
    with pytest.raises(ckpt.CheckpointError, match="cannot read"):
        ckpt.load_checkpoint(tmp_path / "garbage.pth")
    with pytest.raises(ckpt.CheckpointError, match="not found"):
        ckpt.load_checkpoint(tmp_path / "missing.pth")


def test_rng_state_restores_python_numpy_torch(tmp_path):
    random.seed(1)
    np.random.seed(1)
    torch.manual_seed(1)
    model, _, _ = _trained()
    path = ckpt.save_checkpoint(tmp_path / "m.pth", ckpt.build_state(model))
    expected = (random.random(), float(np.random.rand()), float(torch.rand(1)))
    random.seed(99)
    np.random.seed(99)
    torch.manual_seed(99)
    ckpt.restore_rng_state(ckpt.load_checkpoint(path)["rng"])
    assert (random.random(), float(np.random.rand()), float(torch.rand(1))) == expected


def test_unwrap_model_returns_inner_module():
    inner = torch.nn.Linear(2, 2)

    class Wrapper(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.module = inner

    assert ckpt.unwrap_model(Wrapper()) is inner
    assert ckpt.unwrap_model(inner) is inner
