"""The one key map between DIPP's `Predictor.state_dict()` and `DIPPPredictor`.

Every DIPP key keeps its name except the prefixes of the three output heads:

| DIPP prefix | dipp_til prefix  |
| ----------- | ---------------- |
| `plan.`     | `av_decoder.`    |
| `predict.`  | `agent_decoder.` |
| `score.`    | `score_head.`    |

(`predict` is `DIPPPredictor.predict(batch)` here.) Names, order and shapes of the mapped dict
equal `dipp_state_dict.txt`. Loading is strict: a missing or unexpected key, or a shape mismatch,
raises `DIPPStateDictError` listing every problem. A `module.` prefix (DataParallel / DDP
checkpoints) is stripped. DIPP stores the `plan.scale` / `plan.constraint` buffers as int64; they
load into our float32 buffers.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping

import torch
from torch import nn

DIPP_TO_OURS: tuple[tuple[str, str], ...] = (
    ("plan.", "av_decoder."),
    ("predict.", "agent_decoder."),
    ("score.", "score_head."),
)
_DDP_PREFIX = "module."


class DIPPStateDictError(KeyError):
    """A DIPP state dict does not match the model (missing / unexpected keys, shapes)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


def _rename(key: str, pairs: tuple[tuple[str, str], ...]) -> str:
    for old, new in pairs:
        if key.startswith(old):
            return new + key[len(old) :]
    return key


def dipp_key_to_ours(key: str) -> str:
    """DIPP parameter name → DIPPPredictor parameter name."""
    return _rename(key, DIPP_TO_OURS)


def our_key_to_dipp(key: str) -> str:
    """DIPPPredictor parameter name → DIPP parameter name."""
    return _rename(key, tuple((new, old) for old, new in DIPP_TO_OURS))


def to_dipp_state_dict(model: nn.Module) -> OrderedDict[str, torch.Tensor]:
    """The model's state dict under DIPP's names (same order as DIPP's), tensors detached."""
    return OrderedDict((our_key_to_dipp(k), v.detach()) for k, v in model.state_dict().items())


def _strip_ddp(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    if state_dict and all(k.startswith(_DDP_PREFIX) for k in state_dict):
        return {k[len(_DDP_PREFIX) :]: v for k, v in state_dict.items()}
    return dict(state_dict)


def convert_dipp_state_dict(
    model: nn.Module, state_dict: Mapping[str, torch.Tensor]
) -> OrderedDict[str, torch.Tensor]:
    """Rename a DIPP state dict to the model's keys and check it strictly against the model.

    Raises DIPPStateDictError naming every missing key, unexpected key and shape mismatch.
    """
    source = _strip_ddp(state_dict)
    renamed = OrderedDict((dipp_key_to_ours(k), v) for k, v in source.items())
    target = model.state_dict()
    missing = [our_key_to_dipp(k) for k in target if k not in renamed]
    unexpected = [k for k in source if dipp_key_to_ours(k) not in target]
    shapes = [
        f"{our_key_to_dipp(k)}: checkpoint {tuple(v.shape)} vs model {tuple(target[k].shape)}"
        for k, v in renamed.items()
        if k in target and tuple(v.shape) != tuple(target[k].shape)
    ]
    problems = []
    if missing:
        problems.append(f"missing keys ({len(missing)}): {missing}")
    if unexpected:
        problems.append(f"unexpected keys ({len(unexpected)}): {unexpected}")
    if shapes:
        problems.append(f"shape mismatches ({len(shapes)}; is the ModelConfig the checkpoint's?): {shapes}")
    if problems:
        raise DIPPStateDictError("DIPP state dict does not match DIPPPredictor: " + "; ".join(problems))
    return renamed


def load_dipp_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor]) -> nn.Module:
    """Load DIPP-named weights into `model` in place (strict, see `convert_dipp_state_dict`); returns it."""
    model.load_state_dict(convert_dipp_state_dict(model, state_dict), strict=True)
    return model
