"""grad_clip <= 0 disables clipping (upstream PP-TIL fine-tuning does not clip: `--grad_clip 0`)."""

from __future__ import annotations

import pytest
import torch

from dipp_til.config import FinetuneConfig
from dipp_til.learning.loop import StepRunner


@pytest.mark.parametrize("clip", [0.0, -1.0])
def test_non_positive_grad_clip_takes_the_full_gradient_step(clip: float) -> None:
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    x = torch.randn(32, 3)
    y = x @ torch.tensor([[1.0], [-2.0], [0.5]]) + 0.3
    step = StepRunner(torch.optim.SGD(model.parameters(), lr=1.0), model.parameters(), grad_clip=clip)
    before = [p.detach().clone() for p in model.parameters()]
    loss = ((model(x) - y) ** 2).mean() * 1000.0
    grads = torch.autograd.grad(loss, list(model.parameters()), retain_graph=True)
    result = step(lambda: (loss, None))
    full_norm = float(torch.cat([g.flatten() for g in grads]).norm())
    assert full_norm > 5.0  # the default clip (5) would have shortened this step
    assert result.grad_norm == pytest.approx(full_norm, rel=1e-5)
    for p, b, g in zip(model.parameters(), before, grads):
        torch.testing.assert_close(p.detach(), b - g)  # SGD with lr 1: the whole, unclipped gradient


def test_finetune_config_accepts_upstream_no_clipping() -> None:
    assert FinetuneConfig(grad_clip=0.0).grad_clip == 0.0
    assert FinetuneConfig().grad_clip == 5.0  # our default is unchanged
