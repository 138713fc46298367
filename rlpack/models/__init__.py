"""Networks: observation planes, the policy/value CNN, TorchRL wrappers, checkpoints.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import NetworkPolicy, from_env, make_actor_critic
    >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
    >>> net = from_env(env, "tiny")
    >>> actor, critic = make_actor_critic(net)
    >>> NetworkPolicy(net)(env.reset())["action"].shape
    torch.Size([2])
"""

from .checkpoint import (VALUE_TARGET, CheckpointError, load_checkpoint, load_network,
                         load_value_network, network_from_payload, network_payload, save_checkpoint)
from .cnn import (PRESETS, EnvShape, NetConfig, NoValueError, PackingNet, ValueHeadBoundError, conv_trunk,
                  from_env, parameter_count)
from .features import num_channels, observation_planes
from .modules import (EnsemblePolicy, NetworkPolicy, make_actor_critic, make_policy_value,
                      masked_distribution, masked_logits, observation_keys)
from .precision import PRECISIONS, bf16_is_fast, resolve_precision
from .soup import average_networks

__all__ = [
    "CheckpointError",
    "EnsemblePolicy",
    "EnvShape",
    "NetConfig",
    "NetworkPolicy",
    "NoValueError",
    "PRESETS",
    "PRECISIONS",
    "PackingNet",
    "VALUE_TARGET",
    "ValueHeadBoundError",
    "average_networks",
    "bf16_is_fast",
    "conv_trunk",
    "from_env",
    "load_checkpoint",
    "load_network",
    "load_value_network",
    "make_actor_critic",
    "make_policy_value",
    "masked_distribution",
    "masked_logits",
    "network_from_payload",
    "network_payload",
    "num_channels",
    "observation_keys",
    "observation_planes",
    "parameter_count",
    "resolve_precision",
    "save_checkpoint",
]
