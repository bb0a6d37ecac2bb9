"""dipp_til.cli: argparse options generated from config dataclasses, and back."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from dipp_til.choices import Method, Structure
from dipp_til.cli import add_config_args, choice, coerce_choices, config_from_args, option, parse_into
from dipp_til.config import FinetuneConfig, PlannerConfig


@dataclass(frozen=True)
class Inner:
    steps: int = option(3, "inner steps")
    names: tuple[str, ...] = option(("a", "b"), "names")


@dataclass(frozen=True)
class Outer:
    rate: float = option(0.5, "a rate")
    flag: bool = option(False, "a switch")
    method: str = choice(Method, Method.TIL, "the method")
    override: str = choice(Structure, "", "optional override", optional=True)
    ids: tuple[int, ...] = option((), "ids")
    shown: int = option(0, "bare flag means 8", const=8)
    hidden: str = option("x", "no option", skip=True)
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        coerce_choices(self)
        if self.rate <= 0:
            raise ValueError("rate must be > 0")


def parse(argv, base=Outer(), aliases=None):
    p = argparse.ArgumentParser(exit_on_error=False)
    add_config_args(p, base, aliases=aliases)
    return p, config_from_args(base, vars(p.parse_args(argv)))


def test_defaults_unchanged_without_options():
    assert parse([])[1] == Outer()


def test_every_kind_of_field():
    argv = ["--rate", "2", "--flag", "--method", "il", "--override", "nn_cf", "--ids", "1,3"]
    argv += ["--shown", "--inner.steps", "7", "--inner.names", "x, y,z"]
    cfg = parse(argv)[1]
    assert cfg.rate == 2.0 and cfg.flag is True and cfg.method is Method.IL
    assert cfg.override is Structure.NN_CF and cfg.ids == (1, 3) and cfg.shown == 8
    assert cfg.inner == Inner(steps=7, names=("x", "y", "z"))
    assert parse(["--no-flag", "--shown", "2"])[1].flag is False
    assert parse(["--shown", "2"])[1].shown == 2


def test_skipped_field_and_aliases():
    p, cfg = parse(["--steps", "4"], aliases={"inner.steps": ("--steps",)})
    assert cfg.inner.steps == 4
    with pytest.raises(SystemExit):
        p.parse_args(["--hidden", "y"])


def test_bad_choice_and_list_are_argparse_errors(capsys):
    for argv in (["--method", "rl"], ["--ids", "1,,2"], ["--ids", "a"]):
        p = argparse.ArgumentParser()
        add_config_args(p, Outer())
        with pytest.raises(SystemExit) as exc:
            p.parse_args(argv)
        assert exc.value.code == 2


def test_validation_error_exits_2_with_message(capsys):
    p = argparse.ArgumentParser()
    add_config_args(p, Outer())
    with pytest.raises(SystemExit) as exc:
        parse_into(p, Outer(), vars(p.parse_args(["--rate", "-1"])))
    assert exc.value.code == 2
    assert "rate must be > 0" in capsys.readouterr().err


def test_choice_coercion_and_plain_to_dict():
    with pytest.raises(ValueError, match="method must be one of il, irl, til"):
        Outer(method="rl")
    cfg = FinetuneConfig(structure="nn_cf", update="nn_cf")
    assert cfg.structure is Structure.NN_CF
    assert type(cfg.to_dict()["structure"]) is str and cfg.to_dict()["structure"] == "nn_cf"
    assert FinetuneConfig.from_dict(cfg.to_dict()) == cfg


def test_help_text_comes_from_metadata():
    p = argparse.ArgumentParser()
    add_config_args(p, FinetuneConfig())
    text = p.format_help()
    assert "--planner.test_iterations" in text and "Gauss-Newton iterations in test mode" in text
    assert "(default: 200)" in text  # lr_step


def test_nested_base_keeps_other_settings():
    base = FinetuneConfig(planner=PlannerConfig(test_iterations=9))
    p = argparse.ArgumentParser()
    add_config_args(p, base)
    need = ["--pretrained", "m.pth", "--train_set", "t", "--users", "u"]
    args = vars(p.parse_args([*need, "--planner.train_iterations", "3", "--grad_clip", "0"]))
    cfg = config_from_args(base, args)
    assert (cfg.planner.train_iterations, cfg.planner.test_iterations, cfg.grad_clip) == (3, 9, 0.0)
