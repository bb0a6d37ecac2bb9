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
    """(script, argv) of each README command line that runs one of the scripts."""
    text = README_TEXT.replace("\\\n", " ")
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
