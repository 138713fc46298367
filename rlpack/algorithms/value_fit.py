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
* :func:`sibling_groups` plays ``K`` copies of each episode that differ in one decision
  only (copy ``k`` takes the network's ``k``-th choice there) on the same sequence, so
  the copies' outcomes differ by that decision alone, not by the items that follow;
  :func:`fit_sibling_differences` fits the value to those differences between siblings,
  the quantity a search compares, and :func:`sibling_error` measures how well it does;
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

__all__ = ["VALUE_TARGET", "DepartingPolicy", "after_departures", "fit_sibling_differences", "fit_value",
           "policy_episodes", "sibling_error", "sibling_groups", "start_at_mean", "value_error"]


def policy_episodes(env: PackingEnv, policy: TensorDictModuleBase, keys: Sequence[str],
                    written: Sequence[str] = ()) -> TensorDictBase:
    """Play ``policy`` once on every row of ``env`` (no resets) and return each decision's
    ``keys`` with the utilisation its episode ended at.

    Args:
        env: a batched env (each row one episode: its sequences or its generator's).
        policy: a module writing ``action``.
        keys: the observation keys to keep (:func:`~rlpack.models.observation_keys`).
        written: keys the policy writes at each decision to keep too (its ``action``, a
            teacher's labels: :class:`~rlpack.algorithms.imitation.TeacherLabels`).

    Returns:
        A flat TensorDict ``[T]`` of ``keys``, ``written``, ``final_utilization`` (float32),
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
            state = td.select(*keys)[live].clone()
            td = policy(td)
            for key in written:
                state.set(key, td.get(key)[live].clone())
            parts.append(state)
            rows.append(live)
            steps.append(torch.full_like(live, step))
            td = step_mdp(env.step(td))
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
        choice: instead of a sample, the network's ``choice``-th most probable action
            (0 = its argmax: no departure; a row with fewer feasible actions keeps its argmax).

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

    def __init__(self, net: PackingNet, departures: torch.Tensor, considered: int = 4, seed: int = 0,
                 choice: int | None = None):
        super().__init__()
        if int(considered) < 2:
            raise ValueError(f"considered must be >= 2 (the argmax and an alternative), got {considered!r}")
        if choice is not None and not 0 <= int(choice) < int(considered):
            raise ValueError(f"choice must be in [0, considered={considered}), got {choice!r}")
        self.net, self.considered = net, int(considered)
        self.choice = None if choice is None else int(choice)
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
        feasible = top.values > torch.finfo(top.values.dtype).min / 2  # [N, considered], ranked
        if self.choice is not None:  # the choice-th, where it is feasible (0: the argmax itself)
            away, has_one = top.indices[:, self.choice], feasible[:, self.choice] & (self.choice > 0)
        else:  # a sample of the alternatives by the network's probabilities, renormalised
            has_one = feasible[:, 1:].any(-1)
            probs = torch.where(feasible[:, 1:], (top.values[:, 1:] - top.values[:, :1]).exp(), 0.0)
            pick = torch.multinomial(torch.where(has_one[:, None], probs, 1.0), 1, generator=self.generator)
            away = top.indices[:, 1:].gather(1, pick).squeeze(-1)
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


def sibling_groups(make_env, net: PackingNet, keys: Sequence[str], departures: torch.Tensor,
                   considered: int = 4) -> tuple[TensorDictBase, TensorDictBase]:
    """Siblings with one future: ``considered`` plays of each episode of ``make_env()`` (the
    same sequences each call), copy ``k`` taking the network's ``k``-th choice at decision
    ``departures[row]`` (:class:`DepartingPolicy` with ``choice=k``) and its argmax elsewhere.

    Returns:
        ``(groups, later)``: ``groups`` ``[E, considered]``, the copies' states right after
        the departure (``keys``), each copy's ``final_utilization`` and ``present`` (False
        where the copy's episode ended at the departure, the choice was infeasible, or the
        episode ended before its departure); ``later``, every decision whose label is the
        network's own outcome from there (:func:`after_departures` of each copy, and copy
        0's whole episodes: copy 0 never departs), flat, for the plain fit.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.models import from_env
        >>> make = lambda: PackingEnv(batch_size=3, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
        >>> net = from_env(make(), "tiny")
        >>> groups, later = sibling_groups(make, net, ["height_map", "buffer"], torch.tensor([0, 1, 2]), 3)
        >>> groups.shape, bool(groups["present"][:, 0].all())
        (torch.Size([3, 3]), True)
    """
    departures = departures.reshape(-1).long()
    E = departures.numel()
    play_keys = list(dict.fromkeys([*keys, "action_mask"]))
    states, finals, presents, later = [], [], [], []
    for k in range(int(considered)):
        data = policy_episodes(make_env(), DepartingPolicy(net, departures, considered, choice=k), play_keys)
        episode, step = data.get("episode"), data.get("step")
        at = (step == departures[episode]).nonzero().squeeze(-1)  # the departing decisions
        child = (step == departures[episode] + 1).nonzero().squeeze(-1)  # the states they lead to
        if child.numel() == 0:
            raise ValueError("no episode went on past its departure: draw the departures within the episodes")
        feasible = torch.zeros(E, dtype=torch.bool)  # the k-th choice existed
        feasible[episode[at]] = data.get("action_mask")[at].sum(-1) > k
        present = torch.zeros(E, dtype=torch.bool)
        present[episode[child]] = True
        row = torch.zeros(E, dtype=torch.long)  # the child's row in ``data`` (any row where absent)
        row[episode[child]] = child
        final = torch.zeros(E)
        final[episode] = data.get("final_utilization")
        states.append(data[row].select(*keys))
        finals.append(final)
        presents.append(present & feasible)
        later.append((data if k == 0 else after_departures(data, departures)).select(
            *keys, "final_utilization", "episode", "step"))
    groups = torch.stack(states, dim=1)
    groups.set("final_utilization", torch.stack(finals, 1))
    present = torch.stack(presents, 1)
    groups.set("present", present & present[:, :1])  # a group needs the network's own choice
    return groups, torch.cat(later)


def _centred(x: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """``x`` minus its mean over each group's present members (``[G, K]``; 0 where absent)."""
    count = present.sum(-1, keepdim=True).clamp(min=1)
    mean = (x * present).sum(-1, keepdim=True) / count
    return torch.where(present, x - mean, 0.0)


def _group_values(net: PackingNet, groups: TensorDictBase) -> torch.Tensor:
    flat = groups.reshape(-1)
    value = net.state_value(*(flat.get(k) for k in observation_keys(net)))
    return value.reshape(groups.shape).float()


def fit_sibling_differences(net: PackingNet, groups: TensorDictBase, epochs: int, batch_size: int = 64,
                            lr: float = 3e-4, difference_weight: float = 10.0,
                            generator: torch.Generator | None = None, lr_decay: float = 1.0) -> dict[str, float]:
    """Fit ``net``'s value (its own trunk and head, in place) to siblings' outcomes: the squared
    error of each present copy's value to its final utilisation, plus ``difference_weight``
    times the squared error of the values' differences within a group (each centred on the
    group's mean) to the outcomes' differences. The outcomes of siblings share their
    future, so their differences carry the decision's effect without the items' luck.

    Args:
        net: a network with a value trunk of its own (see :func:`fit_value`), usually fitted first.
        groups: :func:`sibling_groups`' ``groups``.
        epochs, batch_size (groups a minibatch), lr, generator, lr_decay: as :func:`fit_value`.
        difference_weight: the differences' weight against the plain squared error.

    Returns:
        ``value/loss`` and ``value/difference_loss`` (the last epoch's means a copy),
        ``value/groups``, ``value/updates``, ``value/time_s``.
    """
    check_fit_settings(epochs, batch_size, lr_decay)
    if net.config.shared_trunk or net.value_head is None:
        raise ValueError("fit_sibling_differences trains a value trunk of its own: this network "
                         + ("shares its trunk with the policy" if net.config.shared_trunk
                            else "has no value head"))
    if not float(difference_weight) >= 0:
        raise ValueError(f"difference_weight must be >= 0, got {difference_weight!r}")
    groups = groups[groups.get("present").sum(-1) >= 2].to(net.value_head.weight.device)

    def batch_loss(batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        present = batch.get("present")
        value, target = _group_values(net, batch), batch.get("final_utilization").float()
        copies = present.sum().clamp(min=1)
        plain = (((value - target) ** 2) * present).sum() / copies
        diff = ((_centred(value, present) - _centred(target, present)) ** 2).sum() / copies
        n = present.sum()
        return plain + difference_weight * diff, {"loss": plain * n, "difference": diff * n, "copies": n}

    t0 = time.perf_counter()
    net.train()
    sums, updates = adam_epochs(net.value_parameters(), groups, epochs, batch_size, lr, lr_decay,
                                generator, batch_loss)
    net.eval()
    copies = max(sums.get("copies", 1.0), 1.0)
    return {"value/loss": sums.get("loss", 0.0) / copies, "value/difference_loss": sums.get("difference", 0.0) / copies,
            "value/groups": float(groups.shape[0]), "value/updates": float(updates),
            "value/time_s": time.perf_counter() - t0}


def sibling_error(net: PackingNet, groups: TensorDictBase, batch_size: int = 256) -> dict[str, float]:
    """How well ``net``'s value ranks siblings (:func:`sibling_groups`): the squared error of
    its centred differences against the outcomes', the share of the outcomes' difference
    variance that explains (``explained``), and how often its best copy is the outcomes'
    best (``best_agrees``; groups with a tie at the top count as agreeing when it picks one
    of them), beside how often the network's own choice, copy 0, is (``network_agrees``), and
    the paired difference of the two over the groups (``agrees_minus_network`` ± its
    ``_stderr``)."""
    groups = groups[groups.get("present").sum(-1) >= 2]
    with torch.no_grad():
        value = torch.cat([_group_values(net, groups[i:i + batch_size])
                           for i in range(0, groups.shape[0], batch_size)])
    present, target = groups.get("present"), groups.get("final_utilization").float()
    dv, dt = _centred(value, present), _centred(target, present)
    n = present.sum().clamp(min=1)
    mse, variance = float(((dv - dt) ** 2).sum() / n), float((dt ** 2).sum() / n)
    pick = torch.where(present, value, -torch.inf).argmax(-1)
    best = torch.where(present, target, -torch.inf).amax(-1)
    agrees = (target.gather(1, pick[:, None]).squeeze(1) >= best).float()
    network = (target[:, 0] >= best).float()
    paired = agrees - network
    return {"mse": mse, "variance": variance, "explained": 1.0 - mse / max(variance, 1e-12),
            "best_agrees": float(agrees.mean()), "network_agrees": float(network.mean()),
            "agrees_minus_network": float(paired.mean()),
            "agrees_minus_network_stderr": float(paired.std() / max(paired.numel(), 1) ** 0.5),
            "groups": float(groups.shape[0])}
