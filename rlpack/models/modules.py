"""TorchRL/TensorDict wrappers of :class:`~rlpack.models.cnn.PackingNet`: masking, actors, policy.

* :func:`masked_logits` / :func:`masked_distribution`: logits with infeasible
  actions pushed to the dtype's lowest value (probability exactly 0, stays finite
  when a row has no feasible action) or a ``MaskedCategorical`` over them.
* :func:`make_policy_value`: two ``TensorDictModule`` s reading the env keys and
  writing ``logits`` and ``state_value`` (the AlphaBPP recipe's networks).
* :func:`make_actor_critic`: a ``ProbabilisticActor`` (``MaskedCategorical`` over the
  flat action) and a ``ValueOperator`` for PPO / A2C / ACKTR.
* :class:`NetworkPolicy`: a greedy or sampling policy module that writes
  ``action`` (``--policy network --checkpoint PATH`` of the evaluation recipe).
* :class:`EnsemblePolicy`: the greedy move of several networks' mean masked
  log-policy, a logit ensemble (``--policy ensemble``).

All read only the fair observation keys ``height_map``, ``buffer``, ``lookahead``
(when the net was built with lookahead) and ``action_mask``.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import from_env
    >>> env = PackingEnv(batch_size=3, bin_size=(4, 4, 4), size_range=(1, 2),
    ...                  seed=0)
    >>> policy = NetworkPolicy(from_env(env, "tiny"))
    >>> td = env.rollout(100, policy, break_when_all_done=True)
    >>> bool(td["next", "done"][:, -1].all())
    True
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor, ValueOperator

from .averaging import symmetry_averaged_probs
from .cnn import PackingNet
from .masking import masked_logits


def observation_keys(net: PackingNet) -> list[str]:
    """The env keys a network reads, in its inputs' order: ``height_map``, ``buffer``
    (then ``lookahead`` when its shape has one, and ``action_mask`` with
    ``NetConfig(mask_planes=True)`` or ``score_planes``).

    Examples:
        >>> from rlpack.models import EnvShape, PackingNet
        >>> observation_keys(PackingNet(EnvShape((4, 4, 4), lookahead=2), "tiny"))
        ['height_map', 'buffer', 'lookahead']
    """
    return (["height_map", "buffer"] + (["lookahead"] if net.shape.lookahead else [])
            + (["action_mask"] if net.config.reads_mask else []))


def masked_distribution(logits: Tensor, mask: Tensor) -> MaskedCategorical:
    """A ``MaskedCategorical`` over the flat action (finite on all-infeasible rows).

    Examples:
        >>> d = masked_distribution(torch.zeros(2, 3), torch.tensor([[1, 0, 1], [0, 1, 0]]).bool())
        >>> d.probs[1].tolist()
        [0.0, 1.0, 0.0]
    """
    return MaskedCategorical(logits=logits, mask=mask.bool(),
                             neg_inf=torch.finfo(logits.dtype).min)


class _Logits(nn.Module):
    """``net.policy_logits`` as a module (so TensorDictModule can map keys to it)."""

    def __init__(self, net: PackingNet):
        super().__init__()
        self.net = net

    def forward(self, *obs: Tensor) -> Tensor:
        return self.net.policy_logits(*obs)


class _Value(nn.Module):
    """``net.state_value`` as a module."""

    def __init__(self, net: PackingNet):
        super().__init__()
        self.net = net

    def forward(self, *obs: Tensor) -> Tensor:
        return self.net.state_value(*obs)


def make_policy_value(net: PackingNet) -> tuple[TensorDictModule, TensorDictModule]:
    """Two TensorDictModules over ``net``: one writes ``logits``, one ``state_value``.

    Both read :func:`observation_keys`; the logits are unmasked (mask them with
    :func:`masked_logits` or wrap the policy module in a ``ProbabilisticActor``).
    They share ``net``'s parameters (separate trunks unless ``shared_trunk``).

    Args:
        net: the network (:func:`~rlpack.models.from_env`).

    Returns:
        ``(policy_module, value_module)``.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import from_env
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
        >>> policy, value = make_policy_value(from_env(env, "tiny"))
        >>> td = value(policy(env.reset()))
        >>> td["logits"].shape, td["state_value"].shape
        (torch.Size([2, 16]), torch.Size([2, 1]))

        Plugging the policy into TorchRL's actor by hand:

        >>> from torchrl.modules import MaskedCategorical, ProbabilisticActor
        >>> actor = ProbabilisticActor(policy, in_keys={"logits": "logits", "mask": "action_mask"},
        ...                            distribution_class=MaskedCategorical)
        >>> actor(env.reset())["action"].shape
        torch.Size([2])
    """
    keys = observation_keys(net)
    return (TensorDictModule(_Logits(net), in_keys=keys, out_keys=["logits"]),
            TensorDictModule(_Value(net), in_keys=keys, out_keys=["state_value"]))


def make_actor_critic(net: PackingNet, *, return_log_prob: bool = True,
                      ) -> tuple[ProbabilisticActor, ValueOperator]:
    """A ``ProbabilisticActor`` (masked categorical over the flat action) and a ``ValueOperator``.

    The actor writes ``logits``, ``action`` and (with ``return_log_prob``)
    ``action_log_prob``; the critic writes ``state_value``. Use a net with
    ``NetConfig(value_tanh=False)`` for unbounded returns and ``shared_trunk=True``
    for the usual actor-critic (the trunk then runs once per module call).

    Args:
        net: the network (:func:`~rlpack.models.from_env`).
        return_log_prob: write ``action_log_prob`` (needed by PPO).

    Returns:
        ``(actor, critic)``.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import NetConfig, from_env
        >>> from torchrl.objectives import ClipPPOLoss
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
        >>> cfg = NetConfig.preset("tiny", shared_trunk=True, value_tanh=False)
        >>> actor, critic = make_actor_critic(from_env(env, cfg))
        >>> td = critic(actor(env.reset()))
        >>> bool(td["action_mask"].gather(1, td["action"][:, None]).all())
        True
        >>> loss = ClipPPOLoss(actor, critic)  # A2CLoss(actor, critic) likewise
    """
    policy, _ = make_policy_value(net)
    actor = ProbabilisticActor(
        policy,
        in_keys={"logits": "logits", "mask": "action_mask"},
        out_keys=["action"],
        distribution_class=MaskedCategorical,
        distribution_kwargs={"neg_inf": torch.finfo(torch.float32).min},
        return_log_prob=return_log_prob,
    )
    critic = ValueOperator(_Value(net), in_keys=observation_keys(net), out_keys=["state_value"])
    return actor, critic


class NetworkPolicy(TensorDictModuleBase):
    """Write ``action`` from the network's masked logits: argmax (greedy) or a sample.

    With ``average_symmetries`` it acts on the mean of the network's policies seen in
    the bin's symmetric frames (:func:`~rlpack.models.averaging.symmetry_averaged_probs`:
    8 views of a square bin in one batched pass), still reading only the observation.

    Runs without gradients. Rows with no feasible action get action 0 (the env
    leaves a done row untouched). Sampling uses its own generator (``seed``), so
    runs are reproducible and no global RNG state is touched.

    Args:
        net: the network.
        mode: ``"greedy"`` or ``"sample"``.
        seed: seed of the sampling generator.
        average_symmetries: act on the policy averaged over the bin's symmetries.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import from_env
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
        >>> policy = NetworkPolicy(from_env(env, "tiny"), mode="sample", seed=0)
        >>> policy(env.reset())["action"].shape
        torch.Size([2])

        From a checkpoint (what ``--policy network --checkpoint PATH`` does):
        ``NetworkPolicy.from_checkpoint("run/net.pt", device="cpu")``.
    """

    def __init__(self, net: PackingNet, mode: str = "greedy", seed: int = 0,
                 average_symmetries: bool = False):
        super().__init__()
        if mode not in ("greedy", "sample"):
            raise ValueError(f"mode must be 'greedy' or 'sample', got {mode!r}")
        self.net = net
        self.mode = mode
        self.seed = int(seed)
        self.average_symmetries = bool(average_symmetries)
        self._generator: torch.Generator | None = None
        self.obs_keys = observation_keys(net)
        self.in_keys = list(dict.fromkeys(self.obs_keys + ["action_mask"]))
        self.out_keys = ["action"]

    @classmethod
    def from_checkpoint(cls, path, device: str | torch.device = "cpu", mode: str = "greedy",
                        seed: int = 0, bin_size: Sequence[int] | None = None,
                        average_symmetries: bool = False) -> "NetworkPolicy":
        """Load the network of a checkpoint (:func:`~rlpack.models.load_network`), at
        ``bin_size`` when given (a network trained at 10x10 acting at 20x20, say)."""
        from .checkpoint import load_network

        return cls(load_network(path, device, bin_size=bin_size), mode=mode, seed=seed,
                   average_symmetries=average_symmetries)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = [tensordict.get(k) for k in self.obs_keys]
        mask = tensordict.get("action_mask")
        if self.average_symmetries:  # scores: probabilities averaged over the views
            scores = symmetry_averaged_probs(self.net, *obs[:2], mask,
                                             tensordict.get("lookahead", None))
        else:  # scores: masked logits
            with torch.no_grad():
                scores = masked_logits(self.net.policy_logits(*obs), mask)
        if self.mode == "greedy":
            action = scores.argmax(-1)
        else:
            if self._generator is None or self._generator.device != scores.device:
                self._generator = torch.Generator(device=scores.device)
                self._generator.manual_seed(self.seed)
            probs = scores if self.average_symmetries else scores.softmax(-1)
            action = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1,
                                       generator=self._generator)
            action = action.reshape(scores.shape[:-1])
        action = torch.where(mask.any(-1), action, 0)
        tensordict.set("action", action)
        return tensordict


class EnsemblePolicy(TensorDictModuleBase):
    """Write ``action``: the argmax of several networks' mean masked log-policy.

    A logit ensemble (a product of the members' policies): each member reads only its own
    observation keys, so members may differ in architecture (mask or score planes, width),
    not in buffer size or rotations. Greedy, without gradients; rows with no feasible
    action get action 0.

    Args:
        nets: two or more networks.

    Raises:
        ValueError: fewer than two networks, or members for different env shapes.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import from_env
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
        >>> net = from_env(env, "tiny")
        >>> td = env.reset()
        >>> bool(torch.equal(EnsemblePolicy([net, net])(td.clone())["action"],
        ...                  NetworkPolicy(net)(td.clone())["action"]))
        True
    """

    def __init__(self, nets: Sequence[PackingNet]):
        super().__init__()
        if len(nets) < 2:
            raise ValueError(f"an ensemble needs at least two networks, got {len(nets)}")
        for i, net in enumerate(nets):
            if net.shape != nets[0].shape:
                raise ValueError(f"member {i} is for {net.shape}, member 0 for {nets[0].shape}")
        self.nets = nn.ModuleList(nets)
        self.member_keys = [observation_keys(net) for net in nets]
        self.in_keys = list(dict.fromkeys([k for keys in self.member_keys for k in keys]
                                          + ["action_mask"]))
        self.out_keys = ["action"]

    @classmethod
    def from_checkpoints(cls, paths: Sequence, device: str | torch.device = "cpu",
                         bin_size: Sequence[int] | None = None) -> "EnsemblePolicy":
        """Load each member with :func:`~rlpack.models.load_network` (at ``bin_size``)."""
        from .checkpoint import load_network

        return cls([load_network(p, device, bin_size=bin_size) for p in paths])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("action_mask")
        with torch.no_grad():
            scores = sum(masked_logits(net.policy_logits(*[tensordict.get(k) for k in keys]),
                                       mask).log_softmax(-1)
                         for net, keys in zip(self.nets, self.member_keys))
        action = torch.where(mask.any(-1), scores.argmax(-1), 0)
        tensordict.set("action", action)
        return tensordict
