"""Style error (README "Open-loop evaluation"): (1/7) Σ |mean features − expectation|."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dipp_til.style.error import feature_distance, feature_expectation, frame_style_error, style_error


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


def test_style_error_uses_batch_mean():
    f = torch.tensor([[0.0] * 7, [0.2] * 7])
    target = torch.full((7,), 0.3)
    assert style_error(f, target).item() == pytest.approx(0.2)
    assert frame_style_error(f, target).tolist() == pytest.approx([0.3, 0.1])


def test_style_error_aggregations_differ():
    # Set-level (error of the mean features, PP-TIL open loop) vs per-frame errors averaged
    # (PP-TIL closed loop): features on both sides of the target cancel only in the first.
    f = torch.tensor([[0.0] * 7, [0.4] * 7])
    target = torch.full((7,), 0.3)
    assert style_error(f, target).item() == pytest.approx(0.1)
    assert frame_style_error(f, target).mean().item() == pytest.approx(0.2)


def test_feature_distance_numpy_float64_is_the_python_sum():
    # open-loop records compute it in float64 on the features' python floats
    a, b = [0.1, 0.25, -0.3, 1e-3, 2.0, 0.0, 0.7], [0.2, 0.05, 0.1, 0.0, 1.5, 0.3, 0.7]
    expected = sum(abs(x - y) for x, y in zip(a, b)) / 7
    assert float(feature_distance(np.asarray(a), np.asarray(b))) == expected
