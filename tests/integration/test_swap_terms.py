"""The README's cost-term swap, end to end: its shell commands (pretrain → fine-tune → evaluate with
`examples.cautious_speed`) run verbatim through each script's main() on a tiny synthetic set."""

from __future__ import annotations

import glob
import json
import re
import shlex
from pathlib import Path

import pytest
import torch

import finetune_til
import open_loop_test
import train_pretrain
from dipp_til.data.frame_factory import write_turning_frames
from dipp_til.data.users import build_users
from dipp_til.learning.checkpoint import load_checkpoint
from examples.cautious_speed import SWAP_TERMS

REPO = Path(__file__).resolve().parents[2]

SCRIPTS = {
    "train_pretrain.py": train_pretrain,
    "finetune_til.py": finetune_til,
    "open_loop_test.py": open_loop_test,
}


def readme_commands() -> list[str]:
    """The shell commands of the README swap section's bash block (continuation lines joined)."""
    text = (REPO / "README.md").read_text().split("## Swapping a planner cost term", 1)[1]
    block = re.search(r"```bash\n(.*?)```", text, flags=re.S)
    assert block, "no bash block in the swap section"
    return [c.strip() for c in block.group(1).replace("\\\n", " ").splitlines() if c.strip()]


def run(command: str, env: dict[str, str]) -> int:
    """Run `python SCRIPT args…` in-process: $VARS substituted, globs expanded as the shell would."""
    words = shlex.split(command)
    assert words[0] == "python" and words[1] in SCRIPTS, command
    argv = []
    for w in words[2:]:
        w = re.sub(r"\$(\w+)", lambda m: env[m.group(1)], w)
        argv += sorted(glob.glob(w)) if "*" in w else [w]
    return SCRIPTS[words[1]].main(argv)


@pytest.fixture(scope="module")
def swapped(tmp_path_factory):
    root = tmp_path_factory.mktemp("swap")
    write_turning_frames(root / "frames" / "train", 8, seed=2)
    write_turning_frames(root / "frames" / "test", 8, seed=1)
    build_users(str(root / "frames" / "test"), str(root / "users"), num_users=1, frames_per_user=2, seed=3)
    env = {"FRAMES": str(root / "frames"), "USERS": str(root / "users"), "RUN": str(root / "run")}
    commands = readme_commands()
    assert [shlex.split(c)[1] for c in commands] == list(SCRIPTS)
    for command in commands:
        assert run(command, env) == 0, command
    return root / "run", env, commands


@pytest.mark.slow
def test_readme_commands_carry_the_new_term_list(swapped):
    run_dir, _, _ = swapped
    (pre,) = sorted((run_dir / "swap").glob("model_2_*.pth"))
    state = load_checkpoint(pre)
    assert state["cost_terms"] == list(SWAP_TERMS) and "lane_theta" not in state["cost_terms"]
    assert state["cost_module"] == "examples.cautious_speed"
    assert list(state["config"]["planner"]["cost_terms"]) == list(SWAP_TERMS)
    assert state["model"]["av_decoder.cost.2.weight"].shape[0] == len(SWAP_TERMS)  # head sized by the list
    (ft,) = sorted((run_dir / "finetune").glob("user1_rep0.pth"))
    tuned = load_checkpoint(ft)
    assert tuned["cost_terms"] == list(SWAP_TERMS)
    assert list(tuned["config"]["planner"]["cost_terms"]) == list(SWAP_TERMS)
    assert tuned["cost_weights"].shape == (2, len(SWAP_TERMS))
    assert tuned["cost_weights"][:, -2:].tolist() == [[10.0, 10.0]] * 2  # constraints keep human's 10
    report = json.loads((run_dir / "eval" / "summary.json").read_text())
    assert report["cost_terms"] == {"user1_rep0-user1": list(SWAP_TERMS)}
    assert report["summary"]["out"]["frames"] > 0
    assert torch.isfinite(torch.tensor(report["row"]["plan_error_1s"]))


@pytest.mark.slow
def test_disagreeing_explicit_term_list_is_an_error_naming_both(swapped, tmp_path, capsys):
    _, env, commands = swapped
    finetune = commands[1].replace("--out $RUN/finetune", f"--out {tmp_path / 'ft'}")
    default = "speed,acceleration,jerk,steering,steering_change,lane_xy,lane_theta,red_light,safety"
    with pytest.raises(SystemExit) as exc:
        run(f"{finetune} --cost_terms {default}", env)
    assert exc.value.code == 2 and not (tmp_path / "ft").exists()
    err = capsys.readouterr().err
    assert default in err and ",".join(SWAP_TERMS) in err
    with pytest.raises(SystemExit):
        run(f"{commands[2]} --out {tmp_path / 'ev'} --cost_terms {default}", env)
    assert ",".join(SWAP_TERMS) in capsys.readouterr().err and not (tmp_path / "ev").exists()


def test_pretrain_cli_checks_the_term_list(tmp_path, capsys):
    from dipp_til.config import ModelConfig
    from dipp_til.learning.checkpoint import build_state, save_checkpoint
    from dipp_til.model import DIPPPredictor

    frames = tmp_path / "frames"
    write_turning_frames(frames, 2, seed=0)
    base = ["--train_set", str(frames), "--valid_set", str(frames), "--model_config", "small"]
    with pytest.raises(SystemExit) as exc:
        train_pretrain.parse_config([*base, "--cost_terms", "speed,no_such_term"])
    assert exc.value.code == 2 and "no_such_term" in capsys.readouterr().err
    config, _ = train_pretrain.parse_config(
        [*base, "--cost_module", "examples.cautious_speed", "--cost_terms", ",".join(SWAP_TERMS)]
    )
    assert config.planner.cost_terms == SWAP_TERMS and config.planner.cost_module == "examples.cautious_speed"
    net = DIPPPredictor(ModelConfig.small(), SWAP_TERMS)
    ckpt = save_checkpoint(
        tmp_path / "c.pth", build_state(net, cost_terms=SWAP_TERMS, cost_module="examples.cautious_speed")
    )
    resumed, _ = train_pretrain.parse_config([*base, "--resume", str(ckpt)])  # the list comes from the file
    assert (
        resumed.planner.cost_terms == SWAP_TERMS and resumed.planner.cost_module == "examples.cautious_speed"
    )
    with pytest.raises(SystemExit):
        train_pretrain.parse_config([*base, "--resume", str(ckpt), "--cost_terms", "speed,jerk"])
    err = capsys.readouterr().err
    assert "speed,jerk" in err and ",".join(SWAP_TERMS) in err
