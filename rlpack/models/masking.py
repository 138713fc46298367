"""Masking a policy's logits to the feasible actions (shared by the policy modules)."""

from __future__ import annotations

import torch
from torch import Tensor


def masked_logits(logits: Tensor, mask: Tensor) -> Tensor:
    """``logits`` with infeasible entries (``mask`` False) set to the dtype's minimum.

    Softmax then gives exactly 0 there; a row with no feasible action stays finite
    (uniform) instead of NaN.

    Examples:
        >>> p = masked_logits(torch.zeros(3), torch.tensor([True, False, True])).softmax(-1)
        >>> p.tolist()
        [0.5, 0.0, 0.5]
    """
    if mask.shape != logits.shape:
        raise ValueError(f"action_mask shape {tuple(mask.shape)} != logits shape "
                         f"{tuple(logits.shape)}")
    return logits.masked_fill(~mask.bool(), torch.finfo(logits.dtype).min)
