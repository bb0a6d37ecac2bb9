"""`benchmarks.bench_planner`: how many interleaved rounds a case gets (a fake clock: no timing), the
rounds' paired ratios, the table row that gives them and the goal verdicts."""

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
    *_, rounds, _ = bench_planner._timed(fns, repeats=3, warmup=False, min_seconds=1.0)
    assert rounds == 3  # 2.25 s after three rounds: repeats decide
    assert len(calls) == 6


def test_cheap_cases_get_rounds_until_min_seconds(clock):
    calls: list = []
    fns = {"a": _variant(clock, 0.125, calls), "b": _variant(clock, 0.25, calls)}
    timed = bench_planner._timed(fns, repeats=3, warmup=True, min_seconds=2.0)
    wall, _, results, first, rounds, per_round = timed
    assert rounds == 6  # 0.375 s per round: 2.0 s passed in the 6th (warm-up calls not counted)
    assert wall == pytest.approx({"a": 0.125, "b": 0.25})
    assert set(first) == {"a", "b"}
    assert len(calls) == 2 + 2 * 6
    assert results["b"].item() == pytest.approx(0.25)
    assert set(per_round) == {"a", "b"} and all(len(v) == 6 for v in per_round.values())


def test_rounds_are_capped(clock):
    fns = {"a": _variant(clock, 0.001, [])}
    *_, rounds, _ = bench_planner._timed(fns, repeats=2, warmup=False, min_seconds=10.0, max_rounds=7)
    assert rounds == 7


def test_paired_ratios_pair_the_rounds():
    # Round by round the variant takes half the reference's time, while the machine's speed moves 4×:
    # every paired ratio is 0.5, which the ratio of the minima (1 / 4) does not show.
    reference = [4.0, 1.0, 2.0, 8.0]
    variant = [2.0, 0.5, 1.0, 4.0]
    assert bench_planner.paired_ratios(variant, reference) == {"median": 0.5, "low": 0.5, "high": 0.5}
    assert min(variant) / min(reference) == 0.5
    shifted = [4.0, 1.0, 8.0, 2.0]  # the same times, rounds mispaired
    assert bench_planner.paired_ratios(variant, shifted) == {"median": 0.5, "low": 0.125, "high": 2.0}


def test_paired_ratios_median_of_an_even_count():
    assert bench_planner.paired_ratios([1.0, 3.0], [1.0, 1.0]) == {"median": 2.0, "low": 1.0, "high": 3.0}
    with pytest.raises(ValueError):
        bench_planner.paired_ratios([1.0], [1.0, 2.0])


def test_table_gives_the_paired_ratios():
    case = {"mode": "train", "batch": 1, "rounds": 2, "load_avg_1min": [0.1, 0.2]}
    case.update({"autodiff_s": 0.2, "autodiff_cpu_s": 0.1, "fused_s": 0.04, "fused_cpu_s": 0.02})
    case.update({"fused_ratio": 0.2, "fused_cpu_ratio": 0.2})
    case["fused_cpu_ratio_per_round"] = {"median": 0.21, "low": 0.18, "high": 0.3}
    row = bench_planner.table([case], ["autodiff", "fused"]).splitlines()[-1]
    assert "0.200× (0.200×); per round 0.210× (0.180–0.300×)" in row


def test_goal_verdicts_by_minima_and_by_paired_rounds():
    # The ratio of the minima meets the train goal, the median of the paired rounds does not.
    case = {"mode": "train", "fused_cpu_ratio": 0.14, "fused_cpu_ratio_per_round": {"median": 0.16}}
    assert bench_planner._goal_met([case], ["autodiff", "fused"], "cpu_ratio") == {"fused": True}
    assert bench_planner._goal_met([case], ["autodiff", "fused"], "cpu_ratio_per_round") == {"fused": False}
