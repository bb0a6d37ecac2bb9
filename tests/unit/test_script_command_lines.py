"""Every command line of the four top-level scripts written in README.md parses with the generated
parsers (options in brackets included, `{a,b}` as its first choice, `…` a term name, `...` the
script's first command line)."""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = ("train_pretrain", "finetune_til", "open_loop_test", "closed_loop_test")


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"_readme_{name}", REPO / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def readme_commands() -> list[tuple[str, list[str]]]:
    """(script, argv) of each command line in a README code block that runs one of the scripts."""
    blocks = re.findall(r"```(\w*)\n(.*?)```", README_TEXT, flags=re.S)
    text = "\n".join(body for lang, body in blocks if lang in ("", "bash", "sh")).replace("\\\n", " ")
    out, first = [], {}
    for line in text.splitlines():
        match = re.search(r"\b(" + "|".join(SCRIPTS) + r")\.py (.*)$", line)
        if not match or line.lstrip().startswith(("└", "#")) or "--" not in match.group(2):
            continue
        args = re.sub(r"\{([^,}]+)[^}]*\}", r"\1", match.group(2))  # {a,b} → a
        args = re.sub(r"[\[\]]", " ", args).replace("...", " ")
        args = args.replace(",…", "").replace("…", "speed").replace("$", "")
        argv = shlex.split(args)
        if "..." in match.group(2):  # "the rest as above": the script's first full command line
            argv = first[match.group(1)] + argv
        first.setdefault(match.group(1), argv)
        out.append((match.group(1), argv))
    return out


README_TEXT = (REPO / "README.md").read_text()
COMMANDS = readme_commands()


def test_readme_has_the_command_lines():
    assert {name for name, _ in COMMANDS} == set(SCRIPTS)
    assert len(COMMANDS) >= 10


@pytest.mark.parametrize(("name", "argv"), COMMANDS, ids=[f"{n}-{i}" for i, (n, _) in enumerate(COMMANDS)])
def test_readme_command_line_parses(name, argv):
    args = vars(_script(name).build_parser().parse_args(argv))
    for flag in argv:
        if flag.startswith("--") and not flag.startswith("--no-"):
            key = flag[2:]
            assert key in args or key.replace("cost_", "planner.cost_") in args, flag


def test_finetune_sets_schedule_clip_and_planner(tmp_path):
    from dipp_til.cli import config_from_args
    from dipp_til.config import FinetuneConfig

    argv = [
        "--pretrained",
        "p.pth",
        "--train_set",
        "t",
        "--users",
        "u",
        "--lr_step",
        "100",
        "--grad_clip",
        "0",
    ]
    argv += [
        "--planner.train_iterations",
        "3",
        "--planner.jacobians",
        "autodiff",
        "--cost_terms",
        "speed,jerk",
    ]
    args = vars(_script("finetune_til").build_parser().parse_args(argv))
    assert args["planner.cost_terms"] == ("speed", "jerk")  # the documented alias
    cfg = config_from_args(FinetuneConfig(), args)
    assert (cfg.lr_step, cfg.grad_clip, cfg.planner.train_iterations) == (100, 0.0, 3)
    assert cfg.planner.jacobians == "autodiff" and cfg.planner.test_iterations == 50


@pytest.mark.parametrize(
    ("option", "value"), [("lr_step", "0"), ("planner.train_iterations", "0"), ("user", "9")]
)
def test_finetune_validation_exits_2(tmp_path, capsys, option, value):
    argv = ["--pretrained", str(tmp_path / "p.pth"), "--train_set", str(tmp_path), "--users", str(tmp_path)]
    with pytest.raises(SystemExit) as err:
        _script("finetune_til").main([*argv, "--out", str(tmp_path / "run"), f"--{option}", value])
    assert err.value.code == 2
    assert option.split(".")[-1] in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_train_pretrain_nested_model_and_planner_options(tmp_path):
    frames = str(tmp_path)
    argv = ["--train_set", frames, "--valid_set", frames, "--model_config", "small", "--model.width", "128"]
    cfg, resume = _script("train_pretrain").parse_config([*argv, "--planner.test_iterations", "7"])
    assert resume is None and cfg.model.width == 128 and cfg.model.ffn == 128  # small's other sizes
    assert cfg.planner.test_iterations == 7 and len(cfg.planner.cost_terms) == 9


@pytest.mark.parametrize("name", ["open_loop_test", "closed_loop_test"])
def test_planner_iterations_zero_is_refused(tmp_path, capsys, name):
    ckpt = tmp_path / "m.pth"
    ckpt.write_bytes(b"")
    test_set = str(tmp_path) if name == "open_loop_test" else str(tmp_path / "s.tfrecord")
    if name == "closed_loop_test":
        (tmp_path / "s.tfrecord").write_bytes(b"")
    with pytest.raises(SystemExit) as err:
        _script(name).parse_config(
            ["--checkpoint", str(ckpt), "--test_set", test_set, "--planner_iterations", "0"]
        )
    assert err.value.code == 2 and "planner_iterations" in capsys.readouterr().err
