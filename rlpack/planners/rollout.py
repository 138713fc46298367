"""Leaf evaluation for the planner: the env as a model, rollout policies, batched rollouts, value nets.

* :class:`EnvModel` steps copies of env states at any batch size with the env's
  own pure ``_step`` (a done row is a no-op), so simulated and real transitions
  are the same code.
* Rollout policies are TorchRL modules writing ``action``: a heuristic by name
  (:data:`rlpack.heuristics.HEURISTICS`), any policy module, or a network writing
  ``logits`` wrapped by :class:`LogitsPolicy` (sampled, or argmax for the baseline).
* :func:`rollout` plays a batch of states to the end and returns the final packed
  volumes; :func:`value_scores` asks a value network instead.

Examples:
    >>> import torch
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, generator="rs", seed=0)
    >>> td = env.reset()
    >>> model = EnvModel(env)
    >>> volume = rollout(model, td, make_rollout_policy("first-fit", env))
    >>> bool((volume > 0).all())
    True
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from rlpack.heuristics import HEURISTICS

#: keys that make up an env state (what :class:`EnvModel` copies and steps)
STATE_KEYS = ("height_map", "buffer", "action_mask", "packed_items", "packed_volume",
              "placed_item", "placed_size", "placed_position", "sequence", "cursor",
              "buffer_index", "sequence_id", "done")


class EnvModel:
    """The env's transition as a model: ``step(td)`` for any number of rows.

    ``PackingEnv._step`` and ``PackingEnv.observe`` work at any batch size; this
    keeps one silent env of the same configuration (without the item source).

    Args:
        env: a :class:`rlpack.envs.PackingEnv` (its bin, buffer, rotations,
            lookahead, rules and backend are used; its item source is not).
        device: where the stepped states live (default: the env's device); the
            model's outputs claim this device, so it must be the states' own.
    """

    def __init__(self, env, device: str | torch.device | None = None):
        self.config = dict(bin_size=env.bin_size, buffer_size=env.buffer_size,
                           rotations=env.rotations, lookahead=env.lookahead, rules=env.rules,
                           backend=env.backend, device=env.device if device is None else device)
        self.bin_size = tuple(env.bin_size)
        self.lookahead = int(env.lookahead)
        self.num_actions = int(env.num_actions)
        from rlpack.envs import PackingEnv

        self._env = PackingEnv(batch_size=1, sequences=[[[1, 1, 1]]], invalid_action="raise",
                               **self.config)

    def step(self, td: TensorDictBase) -> TensorDictBase:
        """One transition of every row (``action`` key); done rows are kept as they are."""
        return self._env._step(td)

    def observe(self, state: dict) -> TensorDictBase:
        """A state TensorDict (mask, lookahead, ``done``) from raw state tensors."""
        return self._env.observe(state)


class LogitsPolicy(TensorDictModuleBase):
    """Turn a network that writes ``logits [N, A]`` into a policy writing ``action``.

    Infeasible actions (``action_mask`` False) are never chosen.

    Args:
        net: a ``TensorDictModuleBase`` reading observation keys and writing ``logits_key``.
        sample: sample from the masked softmax (rollouts) or take the argmax (baseline).
        generator: random stream for sampling.
        temperature: sample from ``softmax(logits / temperature)`` (1 = the network's own
            distribution; smaller is sharper; 0 = the argmax, like ``sample=False``).
        logits_key: where ``net`` writes its logits.
        autocast: run ``net`` under ``torch.autocast`` with this dtype (e.g. ``torch.bfloat16``).
    """

    out_keys = ["action"]

    def __init__(self, net: TensorDictModuleBase, sample: bool = True,
                 generator: torch.Generator | None = None, logits_key: str = "logits",
                 autocast: torch.dtype | None = None, temperature: float = 1.0):
        super().__init__()
        if temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {temperature!r}")
        self.net = net
        self.sample = bool(sample) and temperature > 0
        self.temperature = float(temperature)
        self.generator = generator
        self.logits_key = logits_key
        self.autocast = autocast
        self.in_keys = list(dict.fromkeys([*getattr(net, "in_keys", ["height_map", "buffer"]),
                                           "action_mask"]))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("action_mask")
        logits = masked_logits(self.net, tensordict, self.logits_key, self.autocast)
        if self.sample:
            probs = torch.softmax(logits.float() / self.temperature, -1)
            probs = torch.where(mask.any(-1, keepdim=True), probs, 1.0)
            action = torch.multinomial(probs, 1, generator=self.generator).squeeze(-1)
        else:
            action = logits.argmax(-1)
        tensordict.set("action", action)
        return tensordict


def _autocast(td: TensorDictBase, dtype: torch.dtype | None):
    device = td.device.type if td.device is not None else "cpu"
    return torch.autocast(device, dtype=dtype, enabled=dtype is not None)


def masked_logits(net: TensorDictModuleBase, td: TensorDictBase, logits_key: str = "logits",
                  autocast: torch.dtype | None = None) -> Tensor:
    """The network's logits with infeasible actions at ``-inf`` (``[N, A]`` float32)."""
    with _autocast(td, autocast):
        out = net(td.select(*[k for k in getattr(net, "in_keys", td.keys()) if k in td.keys()]))
    logits = out.get(logits_key).float()
    mask = td.get("action_mask")
    if logits.shape != mask.shape:
        raise ValueError(f"network logits have shape {tuple(logits.shape)}, the action mask "
                         f"{tuple(mask.shape)}")
    return logits.masked_fill(~mask, float("-inf"))


def make_rollout_policy(spec: str | TensorDictModuleBase | Callable, env, **kwargs) -> TensorDictModuleBase:
    """A policy module from a heuristic name (a key of :data:`rlpack.heuristics.HEURISTICS`) or a module.

    Raises:
        ValueError: an unknown heuristic name (the message lists the known ones).

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> type(make_rollout_policy("first-fit", PackingEnv())).__name__
        'FirstFit'
    """
    if isinstance(spec, str):
        if spec not in HEURISTICS:
            raise ValueError(f"unknown policy {spec!r} for rollouts; "
                             f"known heuristics: {sorted(HEURISTICS)}")
        return HEURISTICS[spec].from_env(env, **kwargs)
    if callable(spec):
        return spec
    raise TypeError(f"rollout policy must be a heuristic name or a policy module, got {type(spec)!r}")


def rollout(model: EnvModel, td: TensorDictBase, policy: Callable[[TensorDictBase], TensorDictBase],
            max_steps: int | None = None) -> Tensor:
    """Play every row of ``td`` to the end with ``policy``; return final ``packed_volume [R]``.

    Finished rows leave the batch, so the policy and the env only see live rows.

    Args:
        model: the env model.
        td: ``[R]`` states with the :data:`STATE_KEYS` (``done`` rows are left as they are).
        policy: writes ``action`` for any number of rows.
        max_steps: stop after this many steps (default: until every row is done).
    """
    volume = td.get("packed_volume").clone()
    done = td.get("done").reshape(-1)
    index = (~done).nonzero().squeeze(-1)
    keys = [k for k in STATE_KEYS if k in td.keys()] + (["lookahead"] if "lookahead" in td.keys() else [])
    current = td.select(*keys)[index]
    steps = 0
    while index.numel() and (max_steps is None or steps < max_steps):
        current = policy(current)
        nxt = model.step(current)
        volume[index] = nxt.get("packed_volume")
        alive = (~nxt.get("done").reshape(-1)).nonzero().squeeze(-1)  # the step's one read-back
        current = nxt[alive] if alive.numel() < index.numel() else nxt
        index = index[alive]
        steps += 1
    return volume


def value_scores(value_net: TensorDictModuleBase, td: TensorDictBase, value_key: str = "state_value",
                 autocast: torch.dtype | None = None) -> Tensor:
    """A value network's estimate of the score of each state: ``[R]`` float64 in ``[-1, 1]``."""
    keys = [k for k in getattr(value_net, "in_keys", td.keys()) if k in td.keys()]
    with _autocast(td, autocast):
        out = value_net(td.select(*keys))
    return out.get(value_key).reshape(-1).double().clamp(-1.0, 1.0)
