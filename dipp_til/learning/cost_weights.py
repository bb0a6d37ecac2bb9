"""Per-class learnable planner cost weights ("CF", README "Fine-tuning").

One positive weight vector per style class (straight, turn) over the planner terms: the style terms
are learnable (parameterised as log-weights, so they stay positive), the constraint terms keep their
initial value. Initialisations, from the terms' own declarations (`CostTerm.equal_weight` /
`human_weight`; default nine terms shown in order):
    equal      [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 5, 10, 10]   (the paper's NN&CF "None" baseline)
    human      [0.1, 0.5, 0.1, 0.01, 0.5, 0.5, 5, 10, 10]  (the paper's hand-tuned weights)
    pretrained the pretrained predictor's cost head output (1, K), the same for both classes.
The planner squares scaled residuals (objective Σ ||w_k r_k||²), so these are the w_k it receives.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from dipp_til.choices import CostInit
from dipp_til.planning.costs import CostTerm, get_term, preset_weights
from dipp_til.style.classify import STYLE_CLASSES
from dipp_til.types import FrameClass


def initial_weights(
    init: str, terms: Sequence[CostTerm | str], pretrained: torch.Tensor | None = None
) -> torch.Tensor:
    """Initial weight vector (K,) for `init` in {equal, human, pretrained}, in term order.

    terms: term objects (or registered names); a term without the preset's weight raises ValueError
    naming it.
    """
    terms = [t if isinstance(t, CostTerm) else get_term(t) for t in terms]
    if init == CostInit.PRETRAINED:
        if pretrained is None:
            raise ValueError("cost_weights='pretrained' needs the predictor's cost-head output")
        w = pretrained.detach().reshape(-1).to(torch.float32).clone()
        if w.numel() != len(terms):
            raise ValueError(f"pretrained cost weights have {w.numel()} entries for {len(terms)} terms")
        return w
    if init not in tuple(CostInit):
        raise ValueError(f"unknown cost-weight init {init!r}; choose from {', '.join(CostInit)}")
    return torch.tensor(preset_weights(terms, init), dtype=torch.float32)


def network_initial_weights(init: str, terms: Sequence[CostTerm | str], net: nn.Module) -> torch.Tensor:
    """`initial_weights` (K,) of a predictor: `pretrained` reads its cost head (`av_decoder`)."""
    pretrained = None
    if init == CostInit.PRETRAINED:
        with torch.no_grad():
            pretrained = net.av_decoder.cost_weights().cpu()
    return initial_weights(init, terms, pretrained)


class ClassCostWeights(nn.Module):
    """Per-class weights (C, K): learnable positive style weights, fixed constraint weights.

    init: (K,) initial weights (> 0 on style terms); style_mask: (K,) bool, True = learnable style
    term; classes: the frame classes with a row, in row order (default straight, turn).
    """

    def __init__(
        self,
        init: torch.Tensor,
        style_mask: torch.Tensor | Sequence[bool],
        term_names: Sequence[str],
        classes: Sequence[FrameClass] = STYLE_CLASSES,
    ) -> None:
        super().__init__()
        init = torch.as_tensor(init, dtype=torch.float32).reshape(-1)
        mask = torch.as_tensor(style_mask, dtype=torch.bool).reshape(-1)
        if init.numel() != mask.numel() or init.numel() != len(term_names):
            raise ValueError("init, style_mask and term_names must have the same length")
        if not bool((init[mask] > 0).all()):
            raise ValueError("style-term weights must be positive")
        self.term_names = tuple(term_names)
        self.classes = tuple(FrameClass(int(c)) for c in classes)
        self.register_buffer("style_mask", mask)
        self.register_buffer("fixed", init.clone().expand(len(self.classes), -1).clone())
        self.log_style = nn.Parameter(init[mask].log().expand(len(self.classes), -1).clone())

    def row(self, frame_class: FrameClass | int) -> int:
        """Row index of a frame class (raises for classes without weights, e.g. stationary)."""
        try:
            return self.classes.index(FrameClass(int(frame_class)))
        except ValueError as exc:
            raise KeyError(f"no cost weights for class {FrameClass(int(frame_class)).name}") from exc

    def all_weights(self) -> torch.Tensor:
        """(C, K) positive weights in term order."""
        full = self.fixed.clone()
        full[:, self.style_mask] = self.log_style.exp()
        return full

    def forward(self, frame_class: FrameClass | int) -> torch.Tensor:
        """(1, K) weights of one class, as the planner takes them."""
        return self.all_weights()[self.row(frame_class)][None]

    def as_dict(self) -> dict[str, list[float]]:
        """{class name (lower case): [K weights]} for logs and checkpoints."""
        w = self.all_weights().detach().cpu()
        return {c.name.lower(): w[i].tolist() for i, c in enumerate(self.classes)}
