"""finetune_til.py / Algorithm 1 on tiny data: options, exact proportions, trainable sets, learning."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dipp_til.config import FinetuneConfig, ModelConfig
from dipp_til.data import users
from dipp_til.data.frame_factory import write_style_frames
from dipp_til.learning.checkpoint import build_state, load_checkpoint, save_checkpoint
from dipp_til.learning.finetune import FineTuner, load_inputs, run_finetuning
from dipp_til.learning.finetune_data import expert_classes
from dipp_til.learning.finetune_model import load_finetuned, make_cost_weights, plan_features
from dipp_til.learning.losses import planner_ade_fde
from dipp_til.model.predictor import DIPPPredictor
from dipp_til.planning import make_plan_head
from dipp_til.style.error import style_error
from dipp_til.types import FrameClass, ScenarioBatch

REPO = Path(__file__).resolve().parents[2]
TINY = ModelConfig(width=16, lane_hidden=16, heads=2, mode_heads=2, ffn=32)
_spec = importlib.util.spec_from_file_location("finetune_til", REPO / "finetune_til.py")
finetune_til = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(finetune_til)


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> dict[str, Path]:
    """Expert frames (moderate straight and turn driving), 3 users per class, tiny pretrained checkpoints."""
    root = tmp_path_factory.mktemp("finetune")
    expert = [dict(v0=7.0 + 0.4 * i, accel=0.2) for i in range(8)]
    expert += [dict(v0=6.0 + 0.4 * i, curvature=1 / 20, turn_length=31.4) for i in range(8)]
    write_style_frames(root / "train", expert + [dict(v0=0.0)], prefix="train")
    styles = [
        dict(v0=3.0, accel=2.0),
        dict(v0=12.0),
        dict(v0=8.0, accel=1.0),
        dict(v0=3.0, accel=1.5, curvature=1 / 12, turn_length=18.8),
        dict(v0=9.0, curvature=1 / 15, turn_length=23.6),
        dict(v0=6.0, curvature=-1 / 15, turn_length=23.6),
    ]
    specs = [{**s, "v0": s["v0"] + 0.1 * i} for i in range(4) for s in styles]
    write_style_frames(root / "test", specs, prefix="test")
    assert (
        users.main(
            ["--test_set", str(root / "test"), "--save_path", str(root / "users"), "--frames_per_user", "4"]
        )
        == 0
    )
    torch.manual_seed(0)
    model = DIPPPredictor(TINY)
    save_checkpoint(root / "pre.pth", build_state(model, config={"model": TINY.to_dict()}))
    save_checkpoint(root / "bare.pth", build_state(model))
    TINY.to_json(root / "model.json")
    return {
        "root": root,
        "train": root / "train",
        "users": root / "users",
        "pre": root / "pre.pth",
        "bare": root / "bare.pth",
        "model_json": root / "model.json",
    }


def argv(ws, out: Path, *extra: str) -> list[str]:
    return [
        "--pretrained",
        str(ws["pre"]),
        "--train_set",
        str(ws["train"]),
        "--users",
        str(ws["users"]),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


@pytest.mark.parametrize(
    "extra",
    [
        ("--proportion", "1.5"),
        ("--proportion", "-0.1"),
        ("--alpha", "-1"),
        ("--user", "4"),
        ("--structure", "nn", "--update", "cf"),
        ("--users", "MISSING"),
        ("--pretrained", "MISSING"),
    ],
)
def test_invalid_options_exit_2_and_write_nothing(ws, tmp_path, extra, capsys):
    extra = tuple(str(tmp_path / "nothing") if e == "MISSING" else e for e in extra)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        finetune_til.main(argv(ws, out, *extra))
    assert exc.value.code == 2 and not out.exists()
    assert "error:" in capsys.readouterr().err


def test_missing_model_config_is_an_error_unless_given(ws, tmp_path):
    base = argv(ws, tmp_path / "a", "--steps", "0", "--user", "1")
    base[1] = str(ws["bare"])
    with pytest.raises(SystemExit) as exc:
        finetune_til.main(base)
    assert exc.value.code == 2 and not (tmp_path / "a").exists()
    assert finetune_til.main(base + ["--model_config", str(ws["model_json"])]) == 0


class Recorder(FineTuner):
    def losses(self, batch: ScenarioBatch, frame_class: FrameClass):
        self.seen.append((frame_class, list(batch.frame_ids)))
        return super().losses(batch, frame_class)


@pytest.mark.parametrize("n, p", [(8, 0.75), (3, 0.0), (3, 1.0)])
def test_exact_proportion_of_expert_and_user_frames_per_class(ws, tmp_path, n, p):
    cfg = FinetuneConfig(
        pretrained=str(ws["pre"]),
        train_set=str(ws["train"]),
        users=str(ws["users"]),
        user="2",
        update="none",
        batch_size=n,
        proportion=p,
        steps=1,
        out=str(tmp_path),
    )
    inputs = load_inputs(cfg)
    files, classes = expert_classes(cfg.train_set)
    model = inputs.pretrained.build_model()
    head = make_plan_head("nn")
    weights = make_cost_weights(cfg, model, head)
    tuner = Recorder(cfg, model, weights, head, inputs.users[2], files, classes, 0)
    tuner.seen = []
    tuner.run(progress=False)
    by_class = {
        c: {f.stem for f, k in zip(files, classes) if k == int(c)}
        for c in (FrameClass.STRAIGHT, FrameClass.TURN)
    }
    assert [c for c, _ in tuner.seen] == [FrameClass.STRAIGHT, FrameClass.TURN]
    k = int(np.floor(n * p))
    for c, ids in tuner.seen:
        user_ids = set(inputs.users[2][c].batch.frame_ids)
        assert len(ids) == n
        assert all(i in by_class[c] for i in ids[:k]) and all(i in user_ids for i in ids[k:])
        assert len(set(ids[k:])) == min(n - k, len(user_ids))  # distinct user frames while they last


def _state(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model"]


@pytest.mark.parametrize("update", ["none", "nn", "cf", "nn_cf"])
def test_only_intended_parameters_change(ws, tmp_path, update):
    out = tmp_path / update
    code = finetune_til.main(
        argv(
            ws,
            out,
            "--structure",
            "nn_cf",
            "--update",
            update,
            "--user",
            "1",
            "--steps",
            "1",
            "--batch_size",
            "2",
            "--lr",
            "1e-2",
            "--cf_lr",
            "0.1",
        )
    )
    assert code == 0
    ft = load_finetuned(out / "user1_rep0.pth")
    before, after = _state(ws["pre"]), ft.model.state_dict()
    nn_changed = any(not torch.equal(before[k], after[k].cpu()) for k in before)
    init = torch.tensor([0.5] * 6 + [5.0, 10.0, 10.0])
    w = ft.cost_weights.all_weights().detach()
    cf_changed = not torch.allclose(w, init.expand_as(w))
    assert nn_changed == (update in ("nn", "nn_cf")) and cf_changed == (update in ("cf", "nn_cf"))
    assert torch.equal(w[:, 7:], init[7:].expand(2, -1))  # constraint terms fixed
    assert set(ft.expectations) == {FrameClass.STRAIGHT, FrameClass.TURN}
    header = (out / "user1_rep0_log.csv").read_text().splitlines()[0]
    assert header.startswith("step,class,lr,cf_lr,ok,loss,l_il,l_irl,style_error_user")
    assert json.loads((out / "config.json").read_text())["update"] == update


def test_all_users_and_repeats_write_one_checkpoint_each(ws, tmp_path):
    assert (
        finetune_til.main(argv(ws, tmp_path / "r", "--update", "none", "--steps", "0", "--repeats", "2")) == 0
    )
    ckpts = sorted(p.name for p in (tmp_path / "r").glob("*.pth"))
    assert ckpts == [f"user{u}_rep{r}.pth" for u in (1, 2, 3) for r in (0, 1)]
    seeds = {load_checkpoint(tmp_path / "r" / c)["seed"] for c in ckpts}
    assert len(seeds) == 6


def _evaluate(model, batch, expectation) -> tuple[float, float]:
    model.eval()
    traj, feats = plan_features(model, batch, make_plan_head("nn"))
    return float(style_error(feats, expectation)), float(planner_ade_fde(traj, batch.ground_truth[:, 0])[0])


@pytest.mark.slow
def test_til_learns_the_user_style_and_keeps_expert_plans_bounded(ws, tmp_path):
    cfg = FinetuneConfig(
        pretrained=str(ws["pre"]),
        train_set=str(ws["train"]),
        users=str(ws["users"]),
        user="1",
        structure="nn",
        update="nn",
        method="til",
        batch_size=4,
        steps=30,
        lr=3e-3,
        seed=1,
        out=str(tmp_path / "til"),
    )
    inputs = load_inputs(cfg)
    user = inputs.users[1][FrameClass.STRAIGHT]
    files, classes = expert_classes(cfg.train_set)
    expert = ScenarioBatch.from_arrays(
        {
            k: np.stack([np.load(files[i])[k] for i in np.flatnonzero(classes == 1)])
            for k in ("ego", "neighbors", "map_lanes", "map_crosswalks", "ref_line", "gt_future_states")
        }
    )
    pre = inputs.pretrained.build_model()
    style_before, _ = _evaluate(pre, user.batch, user.expectation)
    _, expert_before = _evaluate(pre, expert, user.expectation)
    run_finetuning(cfg, progress=False, inputs=inputs)
    ft = load_finetuned(tmp_path / "til" / "user1_rep0.pth")
    style_after, _ = _evaluate(ft.model, user.batch, user.expectation)
    _, expert_after = _evaluate(ft.model, expert, user.expectation)
    rows = [
        line.split(",") for line in (tmp_path / "til" / "user1_rep0_log.csv").read_text().splitlines()[1:]
    ]
    irl = [float(r[7]) for r in rows if r[1] == "straight"]
    assert np.mean(irl[-5:]) < 0.7 * np.mean(irl[:5])
    assert style_after < 0.7 * style_before
    assert expert_after < max(1.5 * expert_before, expert_before + 1.0)


def test_interrupted_run_resumes_per_step_and_finished_users_are_reused(ws, tmp_path, monkeypatch):
    """Issue 14: a killed fine-tuning run continues from its own progress checkpoint with the result of an
    uninterrupted run; a finished (user, repeat) is reused only while its settings and inputs are the same."""
    from dipp_til.learning import finetune, finetune_resume

    monkeypatch.setattr(finetune_resume, "RESUME_EVERY", 1)
    extra = ("--user", "1", "--steps", "2", "--batch_size", "4", "--lr", "1e-3")
    assert finetune_til.main(argv(ws, tmp_path / "a", *extra)) == 0
    real, calls = finetune.FineTuner.class_step, []

    def dies_in_step_2(self, c):
        calls.append(c)
        if len(calls) == 4:  # second class of step 2: progress was saved after step 1
            raise KeyboardInterrupt
        return real(self, c)

    monkeypatch.setattr(finetune.FineTuner, "class_step", dies_in_step_2)
    with pytest.raises(KeyboardInterrupt):
        finetune_til.main(argv(ws, tmp_path / "b", *extra))
    assert (tmp_path / "b" / "user1_rep0.resume.pth").is_file()
    monkeypatch.setattr(finetune.FineTuner, "class_step", real)
    assert finetune_til.main(argv(ws, tmp_path / "b", *extra)) == 0
    a, b = (load_checkpoint(tmp_path / d / "user1_rep0.pth") for d in ("a", "b"))
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    logs = [(tmp_path / d / "user1_rep0_log.csv").read_text() for d in ("a", "b")]
    assert logs[0] == logs[1]
    assert not (tmp_path / "b" / "user1_rep0.resume.pth").exists()

    final = tmp_path / "b" / "user1_rep0.pth"
    stamp = final.stat().st_mtime_ns
    assert finetune_til.main(argv(ws, tmp_path / "b", *extra)) == 0
    assert final.stat().st_mtime_ns == stamp  # same settings, same inputs: reused
    cfg = FinetuneConfig(pretrained=str(ws["pre"]), train_set=str(ws["train"]), users=str(ws["users"]))
    assert not finetune_resume.finished(final, cfg, 1, 0)  # other settings: not reused


@pytest.mark.parametrize("progress", [True, False])
def test_expert_classes_progress_flag(ws, tmp_path, capsys, progress):
    files, classes = expert_classes(ws["train"], cache_dir=tmp_path, progress=progress)
    assert len(files) == len(classes) > 0 and (tmp_path / "expert_classes.json").is_file()
    assert ("classify experts" in capsys.readouterr().err) == progress
    again = expert_classes(ws["train"], cache_dir=tmp_path, progress=True)  # cached: no bar, same classes
    assert "classify experts" not in capsys.readouterr().err and again[1].tolist() == classes.tolist()
