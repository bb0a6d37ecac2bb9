"""Frozen configuration dataclasses with validation, JSON round trip and an argparse bridge.

Every run folder and checkpoint stores the configs it was made with (`to_dict`). Defaults are
the upstream values (DIPP / PP-TIL); `ModelConfig.small()` is the documented small network used
by tests and `make demo` on CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

C = TypeVar("C", bound="ConfigBase")


class ConfigBase:
    """Mixin: dict / JSON round trip and `replace` for frozen dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
        values = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if f.name in data:
                v = data[f.name]
                values[f.name] = tuple(v) if isinstance(v, list) else v
        return cls(**values)

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True))

    @classmethod
    def from_json(cls: type[C], path: str | Path) -> C:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self: C, **changes: Any) -> C:
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class DataConfig(ConfigBase):
    """Frame extraction constants (SPEC §3.2). Distances in m, angles in degrees where noted."""

    hist_len: int = 20  # steps, current step included
    future_len: int = 50  # steps (5 s at 10 Hz)
    stride: int = 10  # steps between frames
    first_step: int = 20  # first current step t
    num_neighbors: int = 10
    num_lanes: int = 6
    num_crosswalks: int = 4
    num_map_points: int = 100
    ref_line_len: int = 1200  # rows at 0.1 m
    lane_search_radius: float = 3.5  # m, grows by this much per retry
    lane_search_heading: float = 10.0  # degrees, grows by this much per retry
    pedestrian_search_radius: float = 5.0  # m
    dfs_min_points: int = 200  # DFS stops once more than this many points are accumulated
    max_lane_points: int = 300  # points concatenated per lane sequence before resampling
    crosswalk_fan_length: float = 50.0  # m

    def __post_init__(self) -> None:
        for name in ("hist_len", "future_len", "stride", "num_neighbors", "num_lanes", "ref_line_len"):
            _positive(name, getattr(self, name))
        if self.first_step < self.hist_len - 1:
            raise ValueError("first_step must leave a full history (first_step >= hist_len - 1)")


@dataclass(frozen=True)
class ModelConfig(ConfigBase):
    """DIPP predictor sizes. Defaults are DIPP's (7,738,180 parameters)."""

    width: int = 256  # feature width everywhere (LSTM hidden, attention d_model)
    lane_hidden: int = 384  # lane point-net hidden layer
    heads: int = 8  # agent-agent and agent-map cross-attention heads
    mode_heads: int = 4  # multi-modal map attention heads
    ffn: int = 1024  # feed-forward width of attention blocks
    encoder_layers: int = 2  # agent-agent transformer layers
    lstm_layers: int = 2
    modes: int = 3
    num_neighbors: int = 10
    future_len: int = 50
    dropout: float = 0.1

    def __post_init__(self) -> None:
        for name in ("width", "heads", "mode_heads", "ffn", "modes", "future_len"):
            _positive(name, getattr(self, name))
        if self.width % self.heads or self.width % self.mode_heads:
            raise ValueError("width must be divisible by heads and mode_heads")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError("dropout must be in [0, 1)")

    @staticmethod
    def small() -> ModelConfig:
        """The documented small config for tests and the CPU demo (not DIPP's size)."""
        return ModelConfig(width=64, lane_hidden=96, heads=4, mode_heads=4, ffn=128)


@dataclass(frozen=True)
class PlannerConfig(ConfigBase):
    """Theseus planner settings (SPEC §7): train = 2 GN iterations step 0.4, test = 50 step 0.2."""

    train_iterations: int = 2
    train_step_size: float = 0.4
    train_solver: str = "lu"  # "lu" | "cholesky" (dense)
    test_iterations: int = 50
    test_step_size: float = 0.2
    test_solver: str = "cholesky"
    abs_err_tolerance: float = 1e-2
    autograd_mode: str = "vmap"
    jacobians: str = "analytic"  # "analytic" (fast cost functions) | "autodiff" (reference)

    def __post_init__(self) -> None:
        if self.train_solver not in ("lu", "cholesky") or self.test_solver not in ("lu", "cholesky"):
            raise ValueError("solvers must be 'lu' or 'cholesky'")
        if self.jacobians not in ("analytic", "autodiff"):
            raise ValueError("jacobians must be 'analytic' or 'autodiff'")
        _positive("train_iterations", self.train_iterations)
        _positive("test_iterations", self.test_iterations)


@dataclass(frozen=True)
class TrainConfig(ConfigBase):
    """Pretraining (train_pretrain.py, SPEC §8). DIPP's defaults."""

    name: str = "DIPP"
    train_set: str = ""
    valid_set: str = ""
    seed: int = 42
    num_workers: int = 2
    pretrain_epochs: int = 5
    train_epochs: int = 20
    batch_size: int = 32
    learning_rate: float = 2e-4
    use_planning: bool = False
    device: str = "cpu"
    scheduler_step: int = 4  # epochs
    scheduler_gamma: float = 0.5
    grad_clip: float = 5.0
    plan_cost_weight: float = 1e-3
    max_bad_steps: int = 10  # consecutive NaN/inf steps before aborting
    log_dir: str = "training_log"
    max_steps_per_epoch: int = 0  # 0 = full epoch (tests cap it)
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self) -> None:
        _positive("batch_size", self.batch_size)
        _positive("learning_rate", self.learning_rate)
        if self.train_epochs < 1 or self.pretrain_epochs < 0:
            raise ValueError("train_epochs must be >= 1 and pretrain_epochs >= 0")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        if isinstance(data.get("model"), dict):
            data["model"] = ModelConfig.from_dict(data["model"])
        if isinstance(data.get("planner"), dict):
            data["planner"] = PlannerConfig.from_dict(data["planner"])
        return super().from_dict.__func__(cls, data)  # type: ignore[attr-defined]


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add one `--field` option per scalar dataclass field (bools as BooleanOptionalAction)."""
    for f in dataclasses.fields(cls):
        if f.name in skip or dataclasses.is_dataclass(f.type) or f.name in ("model", "planner"):
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if isinstance(default, bool):
            parser.add_argument(f"--{f.name}", action=argparse.BooleanOptionalAction, default=default)
        else:
            parser.add_argument(f"--{f.name}", type=type(default) if default is not None else str, default=default)
