"""`benchmarks.bench_planner._timed`: how many interleaved rounds a case gets (a fake clock: no timing)."""

from __future__ import annotations

import pytest
import torch

from benchmarks import bench_planner


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch):
    fake = FakeClock()
    monkeypatch.setattr(bench_planner.time, "perf_counter", fake)
    return fake


def _variant(clock: FakeClock, seconds: float, calls: list):
    def fn():
        clock.now += seconds
        calls.append(seconds)
        return torch.tensor([seconds])

    return fn


def test_rounds_stop_at_repeats_once_min_seconds_are_spent(clock):
    calls: list = []
    fns = {"a": _variant(clock, 0.5, calls), "b": _variant(clock, 0.25, calls)}
    *_, rounds = bench_planner._timed(fns, repeats=3, warmup=False, min_seconds=1.0)
    assert rounds == 3  # 2.25 s after three rounds: repeats decide
    assert len(calls) == 6


def test_cheap_cases_get_rounds_until_min_seconds(clock):
    calls: list = []
    fns = {"a": _variant(clock, 0.125, calls), "b": _variant(clock, 0.25, calls)}
    wall, _, results, first, rounds = bench_planner._timed(fns, repeats=3, warmup=True, min_seconds=2.0)
    assert rounds == 6  # 0.375 s per round: 2.0 s passed in the 6th (warm-up calls not counted)
    assert wall == pytest.approx({"a": 0.125, "b": 0.25})
    assert set(first) == {"a", "b"}
    assert len(calls) == 2 + 2 * 6
    assert results["b"].item() == pytest.approx(0.25)


def test_rounds_are_capped(clock):
    fns = {"a": _variant(clock, 0.001, [])}
    *_, rounds = bench_planner._timed(fns, repeats=2, warmup=False, min_seconds=10.0, max_rounds=7)
    assert rounds == 7
