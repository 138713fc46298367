"""A network's policy averaged over the bin's symmetries (the 8 views of D4).

The network sees each state in every orientation of the bin that keeps its shape
(all 8 elements of D4 for a square bin, the 4 even ones for a rectangular bin),
each view's probabilities are mapped back to the state's own frame (with the FLB
shift, :func:`rlpack.transforms.apply_symmetry`), and the views are averaged.
The result is exactly equivariant, whatever the network learnt, and it reads only
what the single view reads (the height map, buffer and lookahead): it is the
network's policy at 8 times the inference cost, no search and no hidden items.

Examples:
    >>> import torch
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import from_env
    >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
    >>> td = env.reset()
    >>> probs = symmetry_averaged_probs(from_env(env, "tiny"), td["height_map"],
    ...                                 td["buffer"], td["action_mask"])
    >>> probs.shape, bool(torch.allclose(probs.sum(-1), torch.ones(2)))
    (torch.Size([2, 16]), True)
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict
from torch import Tensor

from rlpack.transforms import INVERSE_TABLE, SymmetryKeys, allowed_elements, apply_symmetry

from .cnn import PackingNet
from .masking import masked_logits

#: the entries :func:`symmetry_averaged_probs` moves between frames
_KEYS = SymmetryKeys(sequence="_unused", placed_size=None, placed_position=None)


def symmetry_averaged_probs(net: PackingNet, height_map: Tensor, buffer: Tensor, mask: Tensor,
                            lookahead: Tensor | None = None,
                            elements: Sequence[int] | None = None) -> Tensor:
    """The mean, over bin symmetries, of the network's masked policy seen in each frame.

    Args:
        net: the network (its ``shape`` gives the bin and ``k``).
        height_map: ``[*B, W, L]``.
        buffer: ``[*B, b, 3]``.
        mask: ``[*B, A]`` feasible actions (flat layout).
        lookahead: ``[*B, n, 3]`` when the net reads it.
        elements: the group elements to average over (default: every element that
            keeps the bin's shape, :func:`rlpack.transforms.allowed_elements`).
            ``(0,)`` gives the plain policy.

    Returns:
        ``[*B, A]`` probabilities, zero on infeasible actions, summing to 1 on rows
        with a feasible action. All views run in one batched forward pass.

    Raises:
        ValueError: an element that would change a rectangular bin's shape.
    """
    w, l, h = net.shape.bin_size
    allowed = allowed_elements((w, l))
    elements = tuple(allowed if elements is None else (int(g) for g in elements))
    if not elements or any(g not in allowed for g in elements):
        raise ValueError(f"elements must be a non-empty subset of {allowed} for a {w}x{l} bin, "
                         f"got {elements}")
    batch = tuple(height_map.shape[:-2])
    views = len(elements)
    device = height_map.device
    g = torch.tensor(elements, device=device).view(views, *(1,) * len(batch)).expand(views, *batch)
    entries = {"height_map": height_map, "buffer": buffer, "action_mask": mask}
    if lookahead is not None:
        entries["lookahead"] = lookahead
    state = TensorDict(entries, batch_size=batch, device=device).expand(views, *batch)
    image = apply_symmetry(state, g, bin_size=(w, l, h), rotations=net.shape.rotations, keys=_KEYS)
    with torch.no_grad():
        logits = net.policy_logits(image["height_map"], image["buffer"],
                                   lookahead=image.get("lookahead", None),
                                   action_mask=image["action_mask"])
    probs = masked_logits(logits, image["action_mask"]).softmax(-1)
    undo = torch.tensor(INVERSE_TABLE, device=device)[g]
    back = apply_symmetry(TensorDict(buffer=image["buffer"], mcts_policy=probs, batch_size=g.shape),
                          undo, bin_size=(w, l, h), rotations=net.shape.rotations, keys=_KEYS)
    return back["mcts_policy"].mean(0)
