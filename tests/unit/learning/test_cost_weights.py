"""Per-class cost weights: positive, constraint terms fixed, initialisations by term name."""

from __future__ import annotations

import pytest
import torch

from dipp_til.learning.cost_weights import ClassCostWeights, initial_weights
from dipp_til.planning.costs import DEFAULT_TERM_NAMES, SpeedTerm, get_term
from dipp_til.types import FrameClass

MASK = [True] * 7 + [False] * 2


class NoHuman(SpeedTerm):
    """A user term that declares an `equal` weight but no `human` one."""

    name = "no_human"
    equal_weight = 2.0
    human_weight = None


def test_initialisations_in_paper_order():
    assert initial_weights("equal", DEFAULT_TERM_NAMES).tolist() == [0.5] * 6 + [5.0, 10.0, 10.0]
    assert torch.allclose(
        initial_weights("human", DEFAULT_TERM_NAMES), torch.tensor([0.1, 0.5, 0.1, 0.01, 0.5, 0.5, 5, 10, 10])
    )
    head = torch.arange(1.0, 10.0)[None]
    assert initial_weights("pretrained", DEFAULT_TERM_NAMES, head).tolist() == head[0].tolist()
    # order follows the term list, not a fixed position
    swapped = ("safety",) + DEFAULT_TERM_NAMES[:-1]
    assert initial_weights("equal", swapped)[0].item() == 10.0
    with pytest.raises(ValueError, match="'no_human'.*human_weight"):
        initial_weights("human", [get_term("speed"), NoHuman()])
    assert initial_weights("equal", [NoHuman()]).tolist() == [2.0]
    with pytest.raises(ValueError):
        initial_weights("pretrained", DEFAULT_TERM_NAMES)


def test_weights_positive_per_class_and_only_style_terms_learn():
    init = initial_weights("human", DEFAULT_TERM_NAMES)
    cf = ClassCostWeights(init, MASK, DEFAULT_TERM_NAMES)
    assert torch.allclose(cf(FrameClass.STRAIGHT)[0], init) and cf(FrameClass.TURN).shape == (1, 9)
    opt = torch.optim.SGD(cf.parameters(), lr=10.0)
    for _ in range(3):  # push the straight weights hard towards negative values
        opt.zero_grad()
        cf(FrameClass.STRAIGHT).sum().backward()
        opt.step()
    straight, turn = cf(FrameClass.STRAIGHT)[0].detach(), cf(FrameClass.TURN)[0].detach()
    assert (straight > 0).all() and (straight[:7] < init[:7]).all()
    assert torch.equal(straight[7:], init[7:])  # constraint weights fixed
    assert torch.allclose(turn, init)  # the other class is untouched
    with pytest.raises(KeyError):
        cf(FrameClass.STATIONARY)


def test_as_dict_and_validation():
    cf = ClassCostWeights(initial_weights("equal", DEFAULT_TERM_NAMES), MASK, DEFAULT_TERM_NAMES)
    d = cf.as_dict()
    assert set(d) == {"straight", "turn"} and d["turn"][6] == pytest.approx(5.0)
    with pytest.raises(ValueError):
        ClassCostWeights(torch.zeros(9), MASK, DEFAULT_TERM_NAMES)
