"""Style error (README "Open-loop evaluation"): (1/7) Σ |mean features − expectation|."""

from __future__ import annotations

import pytest
import torch

from dipp_til.style.error import feature_expectation, style_error


def test_style_error_known_answer():
    feats = torch.tensor([[0.1, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0]])
    expect = torch.tensor([0.1, 0.01, 0.0, 0.0, 0.03, 0.0, 0.07])
    assert torch.allclose(feature_expectation(feats), torch.tensor([0.2, 0, 0, 0, 0.03, 0, 0]))
    # |0.2-0.1| + |0-0.01| + |0.03-0.03| + |0-0.07| = 0.18 → / 7
    assert style_error(feats, expect).item() == pytest.approx(0.18 / 7)
    assert style_error(feats[:1], feats[0]).item() == 0.0


def test_style_error_rejects_empty():
    with pytest.raises(ValueError):
        style_error(torch.zeros(0, 7), torch.zeros(7))
