"""`torchrun --nproc_per_node=2 train_pretrain.py` on CPU (gloo): both ranks end with identical weights."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dipp_til.config import ModelConfig
from dipp_til.learning.checkpoint import load_checkpoint
from dipp_til.learning.loop import seed_everything
from dipp_til.model import DIPPPredictor

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_torchrun_two_ranks_gloo_identical_weights(tiny_frames, tmp_path):
    dump = tmp_path / "dump"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nnodes=1",
        "--nproc_per_node=2",
        str(REPO / "tests" / "integration" / "ddp_worker.py"),
        str(dump),
        "--name",
        "ddp",
        "--log_dir",
        str(tmp_path),
        "--train_set",
        str(tiny_frames),
        "--valid_set",
        str(tiny_frames),
        "--model_config",
        "small",
        "--num_workers",
        "0",
        "--batch_size",
        "2",
        "--max_steps_per_epoch",
        "2",
        "--pretrain_epochs",
        "1",
        "--train_epochs",
        "2",
        "--use_planning",
        "--seed",
        "5",
    ]
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore", PYTHONPATH=path)
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    output = proc.stdout + proc.stderr
    assert "find_unused_parameters" not in output  # DDP built without the unused-parameter search
    assert output.count("done: ") == 1  # only rank 0 reports

    rank0 = torch.load(dump / "rank0.pt", weights_only=True)
    rank1 = torch.load(dump / "rank1.pt", weights_only=True)
    assert rank0.keys() == rank1.keys()
    for key in rank0:
        assert torch.equal(rank0[key], rank1[key]), key

    seed_everything(5)
    initial = DIPPPredictor(ModelConfig.small()).state_dict()
    changed = [k for k in initial if initial[k].is_floating_point() and not torch.equal(initial[k], rank0[k])]
    assert len(changed) > len(initial) // 2  # the ranks trained (same start as rank 0's seeded init)

    run = tmp_path / "ddp"
    with (run / "train_log.csv").open(newline="") as fh:
        assert [r["epoch"] for r in csv.DictReader(fh)] == ["1", "2"]  # one writer: rank 0
    last = next(run.glob("model_2_*.pth"))
    saved = load_checkpoint(last)["model"]
    assert all(torch.equal(saved[k], rank0[k]) for k in rank0)
    assert "world size 2" in (run / "train.log").read_text()
