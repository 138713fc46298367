"""The packing world: batched TorchRL environment, rules, item sources, gymnasium wrapper.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, generator="cut1", seed=0)
    >>> env.reset()["height_map"].shape
    torch.Size([2, 10, 10])
"""

from .core import ORIENTATIONS, decode_action, encode_action, feasible_mask, orient, place
from .packing import PackingEnv
from .masking import ActionMask
from .gym import ENV_ID, OnlinePackingEnv  # registers "rlpack/OnlinePacking-v0"
from .rules import RULES, get_rule

__all__ = [
    "ActionMask",
    "ENV_ID",
    "OnlinePackingEnv",
    "ORIENTATIONS",
    "PackingEnv",
    "RULES",
    "decode_action",
    "encode_action",
    "feasible_mask",
    "get_rule",
    "orient",
    "place",
]
