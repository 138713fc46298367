"""The search as a TorchRL policy: the network's heads as lean modules, and the MCTS that acts.

:class:`NetworkModule` runs one head of a :class:`~rlpack.models.PackingNet` for the
planner; :class:`SearchPolicy` wraps an :class:`~rlpack.planners.MCTS` so a TorchRL
``Collector`` can step an env with it, writing the search's move, its visit policy
(``mcts_policy``) and the greedy network's baseline return. Used by
:class:`~rlpack.algorithms.AlphaBPP` (see its module for one iteration).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.data import Composite, Unbounded

from rlpack.models import PackingNet, observation_keys
from rlpack.planners import MCTS
from rlpack.planners.rollout import rollout

__all__ = ["NetworkModule", "SearchPolicy"]


class NetworkModule(TensorDictModuleBase):
    """One head of a :class:`~rlpack.models.PackingNet` as a lean TensorDict module.

    Writes ``logits`` (``head="policy"``) or ``state_value`` (``head="value"``) from
    the observation keys, on the device and dtype of the input, whatever the net's
    device (the planner keeps its states on the CPU; the net may sit on a GPU), and
    optionally under ``torch.autocast(dtype)``. It skips the generic key mapping of
    ``TensorDictModule``, which costs as much as a small net's forward pass in the
    search's many small calls.

    Examples:
        >>> from rlpack.models import EnvShape, PackingNet
        >>> from rlpack.envs import PackingEnv
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
        >>> prior = NetworkModule(PackingNet(EnvShape.from_env(env), "tiny"))
        >>> prior(env.reset())["logits"].shape
        torch.Size([2, 16])
    """

    def __init__(self, net: PackingNet, head: str = "policy", dtype: torch.dtype | None = None):
        super().__init__()
        if head not in ("policy", "value"):
            raise ValueError(f"head must be 'policy' or 'value', got {head!r}")
        self.net = net
        self.head = head
        self.dtype = dtype
        self.in_keys = observation_keys(net)
        self.out_keys = ["logits" if head == "policy" else "state_value"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        device = self.net.policy_head.weight.device
        obs = [tensordict.get(k) for k in self.in_keys]
        home = obs[0].device
        with torch.autocast(device.type, dtype=self.dtype or torch.float32,
                            enabled=self.dtype is not None):
            inputs = [o.to(device) for o in obs]
            out = (self.net.policy_logits(*inputs) if self.head == "policy"
                   else self.net.state_value(*inputs))
        tensordict.set(self.out_keys[0], out.float().to(home))
        return tensordict


class SearchPolicy(TensorDictModuleBase):
    """The MCTS as a collector policy, with one baseline per episode (the paper's).

    At an episode's first decision (``packed_items == 0``) the planner's greedy
    baseline policy (the network's argmax) plays the row's true sequence to the end
    from the reset state; its return (reward units, at most 10) is written as
    ``episode_baseline`` and, being a root key, is carried by the collector to the
    episode's later steps. The search gets it as ``baseline_return``
    (``search_baseline="episode"``) or computes its own greedy rollout from each
    state (``"step"``). The planner itself only sees its own input copy, so its
    ``baseline_return`` output never leaks into the next step (a carried
    ``baseline_return`` would otherwise outlive the row's reset).

    Writes ``action``, ``mcts_policy``, ``root_value`` and ``episode_baseline``.

    With ``play="network"`` the written ``action`` is the baseline policy's (the greedy
    network's) instead of the search's, while ``mcts_policy`` stays the search's: the
    targets are then labelled at the states the network reaches (DAgger).
    With ``target="action"`` ``mcts_policy`` is one-hot on the search's move instead of
    the root visit distribution: a sharper target where the visits are flat.

    Args:
        mcts: the planner (built with the network as ``prior_net``).
        search_baseline: ``"episode"`` or ``"step"``.
        play: ``"search"`` (the paper) or ``"network"``.
        target: ``"visits"`` (the paper) or ``"action"``.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import EnvShape, PackingNet
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1")
        >>> prior = NetworkModule(PackingNet(EnvShape.from_env(env), "tiny"))
        >>> policy = SearchPolicy(MCTS(env, simulations=4, rollout_policy="prior",
        ...                            prior_net=prior, oracle=True))
        >>> td = policy(env.reset())
        >>> td["mcts_policy"].shape, bool((td["episode_baseline"] > 0).all())
        (torch.Size([2, 16]), True)
    """

    def __init__(self, mcts: MCTS, search_baseline: str = "episode", play: str = "search",
                 target: str = "visits"):
        super().__init__()
        if search_baseline not in ("episode", "step"):
            raise ValueError(f"search_baseline must be 'episode' or 'step', got {search_baseline!r}")
        if play not in ("search", "network"):
            raise ValueError(f"play must be 'search' or 'network', got {play!r}")
        if target not in ("visits", "action"):
            raise ValueError(f"target must be 'visits' or 'action', got {target!r}")
        self.mcts = mcts
        self.search_baseline = search_baseline
        self.play = play
        self.target = target
        self.in_keys = list(dict.fromkeys(list(mcts.in_keys) + ["sequence", "buffer_index", "done"]))
        self.out_keys = ["action", "mcts_policy", "root_value", "episode_baseline"]
        self._extra = ("placed_item", "placed_size", "placed_position")
        # per-row output spec: a TorchRL Collector reads it instead of running one whole
        # search on a dry-run batch to find the outputs (minutes on large bins)
        self.spec = Composite(action=Unbounded(shape=(), dtype=torch.long),
                              mcts_policy=Unbounded(shape=(mcts.num_actions,)),
                              root_value=Unbounded(shape=()), episode_baseline=Unbounded(shape=()))

    def greedy_return(self, tensordict: TensorDictBase) -> Tensor:
        """Return (reward units) of the baseline policy played from each row to its end."""
        volume = rollout(self.mcts.model, tensordict, self.mcts.baseline_policy)  # reads a copy
        return volume.float() * (10.0 / math.prod(self.mcts.bin_size))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        N = tensordict.shape[0]
        device = tensordict.get("action_mask").device
        start = tensordict.get("packed_items").reshape(N) == 0
        base = tensordict.get("episode_baseline", None)
        base = torch.zeros(N, device=device) if base is None else base.reshape(N).float().clone()
        if bool(start.any()):
            rows = start.nonzero().squeeze(-1)
            with torch.no_grad():
                base[rows] = self.greedy_return(tensordict[rows]).to(device)
        keys = [k for k in list(self.mcts.in_keys) + list(self._extra) + ["done"]
                if k in tensordict.keys()]
        search_td = tensordict.select(*keys)
        if self.search_baseline == "episode":
            search_td.set("baseline_return", base)
        out = self.mcts(search_td)
        for key in ("action", "mcts_policy", "root_value"):
            tensordict.set(key, out.get(key))
        if self.target == "action":
            policy = out.get("mcts_policy")
            tensordict.set("mcts_policy", torch.zeros_like(policy).scatter_(
                -1, out.get("action").long().reshape(N, 1), 1.0))
        if self.play == "network":
            with torch.no_grad():
                played = self.mcts.baseline_policy(tensordict.select(*self.mcts.baseline_policy.in_keys))
            tensordict.set("action", played.get("action").to(device))
        tensordict.set("episode_baseline", base)
        return tensordict
