"""Weight soups: one network whose weights are a weighted mean of several networks' weights.

Networks fine-tuned from one start (siblings: the same run repeated with another seed)
usually stay in one basin of the loss, and the mean of their weights acts as one network
of the same size (Wortsman et al. 2022, "Model soups"). Members must share their
architecture: the same :class:`~rlpack.models.EnvShape`, the same :class:`~rlpack.models.NetConfig`
and the same weight names and shapes; a member without a value part makes the soup
policy only.

Examples:
    >>> import torch
    >>> from rlpack.models import EnvShape, PackingNet
    >>> a, b = PackingNet(EnvShape((4, 4, 4)), "tiny"), PackingNet(EnvShape((4, 4, 4)), "tiny")
    >>> mid = average_networks([a, b])
    >>> w = "policy_head.bias"
    >>> bool(torch.allclose(mid.state_dict()[w], (a.state_dict()[w] + b.state_dict()[w]) / 2))
    True
"""

from __future__ import annotations

from typing import Sequence

import torch

from .cnn import PackingNet


def average_networks(nets: Sequence[PackingNet], weights: Sequence[float] | None = None) -> PackingNet:
    """A new network (eval mode, float32, on the first member's device) holding the
    weighted mean of ``nets``' floating-point weights.

    Args:
        nets: two or more networks of one architecture.
        weights: one non-negative weight a member, not all zero (normalised to sum 1);
            None: equal weights.

    Raises:
        ValueError: fewer than two members, a weight count or value that does not fit,
            or members of different shapes or configs (naming the first that differs
            from member 0, and how).

    Examples:
        >>> from rlpack.models import EnvShape, PackingNet
        >>> a = PackingNet(EnvShape((4, 4, 4)), "tiny")
        >>> average_networks([a, PackingNet(EnvShape((4, 4, 4), buffer_size=2), "tiny")])
        Traceback (most recent call last):
        ...
        ValueError: member 1 is for EnvShape(bin_size=(4, 4, 4), buffer_size=2, rotations=0, lookahead=0), member 0 for EnvShape(bin_size=(4, 4, 4), buffer_size=1, rotations=0, lookahead=0)
    """
    if len(nets) < 2:
        raise ValueError(f"a soup needs at least two networks, got {len(nets)}")
    weights = [1.0] * len(nets) if weights is None else [float(w) for w in weights]
    if len(weights) != len(nets):
        raise ValueError(f"got {len(weights)} weights for {len(nets)} networks")
    if min(weights) < 0 or sum(weights) <= 0:
        raise ValueError(f"weights must be non-negative and not all zero, got {weights}")
    total = sum(weights)
    first = nets[0]
    policy_only = any(n.value_head is None for n in nets)
    members = [n.policy_only() if policy_only else n for n in nets]
    for i, net in enumerate(members):  # one shape and config: the same weight names and shapes
        if net.shape != first.shape:
            raise ValueError(f"member {i} is for {net.shape}, member 0 for {first.shape}")
        if net.config != first.config:
            raise ValueError(f"member {i} has config {net.config}, member 0 {first.config}")
    states = [n.state_dict() for n in members]
    mean = {}
    for key, value in states[0].items():
        if value.is_floating_point():
            mean[key] = sum(w / total * s[key].to(torch.float32) for w, s in zip(weights, states))
        else:
            mean[key] = value
    soup = PackingNet(first.shape, first.config)
    if policy_only:
        soup = soup.policy_only()
    soup.load_state_dict(mean)
    return soup.to(next(first.parameters()).device).eval()
