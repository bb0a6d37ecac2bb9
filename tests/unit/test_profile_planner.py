"""`benchmarks.profile_planner --blocks`: the timed blocks of one train-mode call (counts and nesting;
no timing is asserted) and the methods restored afterwards."""

from __future__ import annotations

from benchmarks.profile_planner import BLOCKS, block_case, format_blocks


def test_blocks_of_a_train_call_and_the_methods_restored():
    before = [getattr(owner, name) for owner, name, _ in BLOCKS]
    result = block_case("fused", "train", 1, calls=1)
    assert [getattr(owner, name) for owner, name, _ in BLOCKS] == before
    labels = [label for _, _, label in BLOCKS]
    assert list(result["blocks"]) == labels
    counts = {label: count for label, (_, count) in result["blocks"].items()}
    # two GN iterations: three points (the initial one and two steps), two linearisations and solves
    assert [counts[label] for label in labels] == [1, 3, 2, 2, 2, 1]
    seconds = {label: sec for label, (sec, _) in result["blocks"].items()}
    solve, backward = seconds[labels[0]], seconds[labels[-1]]
    assert 0 < solve + backward <= result["total_s"]
    assert sum(seconds[label] for label in labels[1:3] + labels[4:5]) <= solve
    assert seconds[labels[3]] <= seconds[labels[2]]  # the factors are made inside the normal equations
    text = format_blocks("fused", "train", 1, result)
    assert text.count("\n") == len(labels) and "backward" in text
