"""A value network for the search's leaves: the utilisation a policy's episode ends at.

The rollout leaves of the seed paper score a state by one greedy rollout on one draw
of the unseen items; the paper's value ablation reads a head trained on the search
loop's ``z`` (an episode's return against its baseline), which is not a property of the
state. Here the value network estimates, for a state, the utilisation the policy's
episode ends at from there, averaged over the futures the generator produces
(AlphaGo's value network, Silver et al. 2016, fitted to a fixed policy's outcomes):

* :func:`policy_episodes` plays a policy (a cell's greedy network) on a batch of
  sequences and keeps every decision's observation with the utilisation its episode
  ended at (``final_utilization``);
* :class:`DepartingPolicy` plays the greedy network but for one placement an episode
  taken from the network's next few choices, and :func:`after_departures` keeps the
  decisions whose labels are still the network's own outcome from there (the states
  a search's alternatives lead to, which the network's own play never visits);
* :func:`fit_value` regresses the network's value head and its own trunk on them (mean
  squared error, Adam; the head starts at the labels' mean, :func:`start_at_mean`); the
  policy's weights do not move;
* :func:`value_error` is the mean squared error on other episodes (held out);
* ``recipes/fit_value.py`` writes the network with ``value_target`` =
  :data:`~rlpack.models.VALUE_TARGET`; :func:`rlpack.models.load_value_network` reads it
  back and ``make_mcts(value_checkpoint=...)`` scores the search's leaves with it
  (``leaf_eval="utilization"``).

Examples:
    >>> import torch
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import from_env, NetworkPolicy, observation_keys
    >>> env = PackingEnv(batch_size=6, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
    >>> net = from_env(env, "tiny")
    >>> data = policy_episodes(env, NetworkPolicy(net), observation_keys(net))
    >>> bool(((data["final_utilization"] > 0) & (data["final_utilization"] <= 1)).all())
    True
    >>> fit_value(net, data, epochs=1, batch_size=16)["value/samples"] == data.shape[0]
    True
"""

from __future__ import annotations

import math
import time
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp

from rlpack.envs import PackingEnv
from rlpack.models import VALUE_TARGET, PackingNet, masked_logits, observation_keys

from .imitation import adam_epochs, check_fit_settings

__all__ = ["VALUE_TARGET", "DepartingPolicy", "after_departures", "fit_value", "policy_episodes",
           "start_at_mean", "value_error"]


def policy_episodes(env: PackingEnv, policy: TensorDictModuleBase, keys: Sequence[str]) -> TensorDictBase:
    """Play ``policy`` once on every row of ``env`` (no resets) and return each decision's
    ``keys`` with the utilisation its episode ended at.

    Args:
        env: a batched env (each row one episode: its sequences or its generator's).
        policy: a module writing ``action``.
        keys: the observation keys to keep (:func:`~rlpack.models.observation_keys`).

    Returns:
        A flat TensorDict ``[T]`` of ``keys``, ``final_utilization`` (float32),
        ``episode`` (the row, int64) and ``step`` (the decision's index in its episode,
        int64), in step order.
    """
    volume = math.prod(env.bin_size)
    parts, rows, steps = [], [], []
    with torch.no_grad():
        td = env.reset()
        done = td.get("done").reshape(-1)
        step = 0
        while not bool(done.all()):
            live = (~done).nonzero().squeeze(-1)
            parts.append(td.select(*keys)[live].clone())
            rows.append(live)
            steps.append(torch.full_like(live, step))
            td = step_mdp(env.step(policy(td)))
            done = td.get("done").reshape(-1)
            step += 1
    final = td.get("packed_volume").reshape(-1).float() / volume
    data = torch.cat(parts)
    episode = torch.cat(rows)
    data.set("episode", episode)
    data.set("step", torch.cat(steps))
    data.set("final_utilization", final[episode])
    return data


class DepartingPolicy(TensorDictModuleBase):
    """The greedy network, but for one decision an episode taken off its first choice.

    Row ``r`` departs at its decision ``departures[r]`` (its ``packed_items`` count: one
    item is packed a decision; rows are the env's, as in :func:`policy_episodes`): it
    places one of the network's next ``considered - 1`` feasible actions, sampled by the
    network's probabilities renormalised over them, instead of its argmax. Every other
    decision is the argmax. From the decision after a departure on, the episode is the
    network's own play from a state its play does not reach: the states a search's
    alternatives lead to (:func:`after_departures` keeps those). A row with no second
    feasible action keeps its argmax. Runs without gradients; its generator is its own.

    Args:
        net: the network.
        departures: ``[N]`` int64, each row's departing decision (a negative one never departs).
        considered: the network's ``considered`` most probable actions hold the departures'
            choices (its first excluded).
        seed: seed of the departures' sampling.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import NetworkPolicy, from_env
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
        >>> net = from_env(env, "tiny")
        >>> td = env.reset()
        >>> away = DepartingPolicy(net, torch.tensor([0, -1]))(td.clone())["action"]
        >>> greedy = NetworkPolicy(net)(td.clone())["action"]
        >>> bool(away[0] != greedy[0]), bool(away[1] == greedy[1])
        (True, True)
    """

    def __init__(self, net: PackingNet, departures: torch.Tensor, considered: int = 4, seed: int = 0):
        super().__init__()
        if int(considered) < 2:
            raise ValueError(f"considered must be >= 2 (the argmax and an alternative), got {considered!r}")
        self.net, self.considered = net, int(considered)
        self.departures = departures.reshape(-1).long()
        self.generator = torch.Generator().manual_seed(int(seed))
        self.obs_keys = observation_keys(net)
        self.in_keys = list(dict.fromkeys(self.obs_keys + ["action_mask"]))
        self.in_keys.append("packed_items")
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("action_mask")
        with torch.no_grad():
            logits = masked_logits(self.net.policy_logits(*(tensordict.get(k) for k in self.obs_keys)),
                                   mask).float()
        top = logits.topk(min(self.considered, logits.shape[-1]), -1)
        alternatives = top.values[:, 1:]
        feasible = alternatives > torch.finfo(alternatives.dtype).min / 2
        probs = torch.where(feasible, (alternatives - top.values[:, :1]).exp(), 0.0)
        has_one = feasible.any(-1)
        pick = torch.multinomial(torch.where(has_one[:, None], probs, 1.0), 1,
                                 generator=self.generator).squeeze(-1)
        away = top.indices[:, 1:].gather(1, pick[:, None]).squeeze(-1)
        step = tensordict.get("packed_items").reshape(-1).long()
        depart = (self.departures.to(logits.device) == step) & has_one
        action = torch.where(depart, away, top.indices[:, 0])
        tensordict.set("action", torch.where(mask.any(-1), action, 0))
        return tensordict


def after_departures(data: TensorDictBase, departures: torch.Tensor) -> TensorDictBase:
    """The decisions of :func:`policy_episodes` under :class:`DepartingPolicy` whose label
    is the network's own outcome from there: those after their episode's departure, and
    every decision of an episode that ended before its departure came.

    Examples:
        >>> from tensordict import TensorDict
        >>> data = TensorDict({"episode": torch.tensor([0, 0, 0, 1, 1]),
        ...                    "step": torch.tensor([0, 1, 2, 0, 1])}, [5])
        >>> after_departures(data, torch.tensor([1, 5]))["step"].tolist()
        [2, 0, 1]
    """
    episode, step = data.get("episode"), data.get("step")
    depart = departures.reshape(-1).long()[episode]
    length = torch.zeros_like(departures.reshape(-1).long()).scatter_reduce(
        0, episode, step + 1, "amax")[episode]
    return data[(step > depart) | (length <= depart)]


def _value_and_target(net: PackingNet, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    value = net.state_value(*(batch.get(k) for k in observation_keys(net)))
    return value.reshape(-1).float(), batch.get("final_utilization").reshape(-1).float()


def fit_value(net: PackingNet, data: TensorDictBase, epochs: int, batch_size: int = 256,
              lr: float = 1e-3, generator: torch.Generator | None = None,
              lr_decay: float = 1.0) -> dict[str, float]:
    """Minimise the squared error of ``net``'s value to ``data["final_utilization"]``.

    Args:
        net: a network with its own value trunk (the paper's two networks); its value
            trunk and head are trained in place (the head from :func:`start_at_mean`),
            its policy is untouched.
        data: :func:`policy_episodes` output.
        epochs: passes over ``data``.
        batch_size: minibatch size.
        lr: Adam's learning rate.
        generator: shuffling RNG (default: torch's global one).
        lr_decay: the learning rate's factor after each epoch (1 = constant).

    Returns:
        ``value/loss`` (the last epoch's mean squared error), ``value/samples``,
        ``value/updates`` and ``value/time_s``.

    Raises:
        ValueError: the network shares its trunk with the policy (fitting the value
            would move the policy), has no value head, or a setting is out of range.
    """
    check_fit_settings(epochs, batch_size, lr_decay)
    if net.config.shared_trunk or net.value_head is None:
        raise ValueError("fit_value trains a value trunk of its own: this network "
                         + ("shares its trunk with the policy" if net.config.shared_trunk
                            else "has no value head"))
    data = data.to(net.value_head.weight.device)
    start_at_mean(net, data.get("final_utilization"))

    def batch_loss(batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        value, target = _value_and_target(net, batch)
        loss = torch.nn.functional.mse_loss(value, target)
        return loss, {"loss": loss * len(target)}

    t0, n = time.perf_counter(), data.shape[0]
    net.train()
    sums, updates = adam_epochs(net.value_parameters(), data, epochs, batch_size, lr, lr_decay,
                                generator, batch_loss)
    net.eval()
    return {"value/loss": sums["loss"] / n, "value/samples": float(n),
            "value/updates": float(updates), "value/time_s": time.perf_counter() - t0}


def start_at_mean(net: PackingNet, target: torch.Tensor) -> None:
    """Set ``net``'s value head to output the mean of ``target`` everywhere (zero weights,
    the bias at the mean, through the tanh when the value has one). Started from an
    output far from every label, the first steps' large errors drive the trunk's units
    dead (seen with a 64x6 trunk at Adam's 1e-3: the fit then sat at a constant)."""
    mean = target.float().mean().clamp(-0.999, 0.999)
    with torch.no_grad():
        net.value_head.weight.zero_()
        net.value_head.bias.fill_(float(torch.atanh(mean)) if net.config.value_tanh else float(mean))


def value_error(net: PackingNet, data: TensorDictBase, batch_size: int = 1024) -> dict[str, float]:
    """``net``'s value against ``data["final_utilization"]``: mean squared error, and the
    same for a constant (the mean target), so ``1 - mse / variance`` is the share of the
    outcome's variance the network explains."""
    with torch.no_grad():
        pairs = [_value_and_target(net, data[start:start + batch_size])
                 for start in range(0, data.shape[0], batch_size)]
    value, target = torch.cat([p[0] for p in pairs]), torch.cat([p[1] for p in pairs])
    mse, variance = float(((value - target) ** 2).mean()), float(target.var(unbiased=False))
    return {"mse": mse, "variance": variance, "explained": 1.0 - mse / max(variance, 1e-12)}
