"""Supervised warm start: fit the policy network to a teacher's moves (AlphaGo's SL stage).

Silver et al. 2016 trained AlphaGo's policy network on expert moves before any
self-play; here the "expert" is any policy of :func:`rlpack.policies.make_policy`
(a heuristic, reading only what the robot sees). :func:`teacher_steps` plays it on
an env through a TorchRL ``Collector`` and keeps ``(observation, action_mask,
action)`` per decision; :func:`fit_policy` minimises the masked cross-entropy of the
network's policy head to those actions (Adam, shuffled minibatches). The value head
is left to the search phase (with rollout leaves it is not read by the search).

With ``actor=`` another policy (the network itself) plays and the teacher only labels
the states it reaches (:class:`TeacherLabels`): DAgger (Ross et al. 2011), which fits
the network where its own mistakes take it, not only along the teacher's path.

:class:`~rlpack.algorithms.AlphaBPP` runs both once, before its first iteration,
when ``pretrain_teacher`` names a policy (the seed paper has no such stage: its
default is off).

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import from_env
    >>> from rlpack.policies import make_policy
    >>> env = PackingEnv(batch_size=4, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1")
    >>> net = from_env(env, "tiny")
    >>> data = teacher_steps(env, make_policy("first-fit", env), episodes=8, keys=["height_map", "buffer"])
    >>> sorted(data.keys())
    ['action', 'action_mask', 'buffer', 'height_map']
    >>> fit_policy(net, data, epochs=1, batch_size=16)["pretrain/samples"] == data.shape[0]
    True
"""

from __future__ import annotations

import time
from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.collectors import Collector

from rlpack.envs import PackingEnv
from rlpack.models import PackingNet, masked_logits, observation_keys

__all__ = ["TeacherLabels", "adam_epochs", "fit_policy", "teacher_steps"]


class TeacherLabels(TensorDictModuleBase):
    """``actor`` moves; ``teacher``'s move at the same state is written as ``teacher_action``.

    Both read the same observation (the teacher a shallow copy, so nothing it writes
    but its ``label_keys`` survives); no gradients. Each of ``label_keys`` the teacher
    writes is kept as ``teacher_<key>`` (a search's ``mcts_policy``, say: the visit
    distribution a distillation fits).

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> from rlpack.policies import make_policy
        >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
        >>> td = TeacherLabels(make_policy("random", env), make_policy("first-fit", env))(env.reset())
        >>> td["teacher_action"].shape == td["action"].shape
        True
    """

    def __init__(self, actor: TensorDictModuleBase, teacher: TensorDictModuleBase,
                 label_keys: tuple[str, ...] = ("action",)):
        super().__init__()
        self.actor, self.teacher = actor, teacher
        self.label_keys = tuple(label_keys)
        self.in_keys = list(dict.fromkeys([*actor.in_keys, *teacher.in_keys]))
        self.out_keys = ["action", *(f"teacher_{key}" for key in self.label_keys)]

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        taught = self.teacher(td.copy())
        labels = {key: taught.get(key) for key in self.label_keys}
        td = self.actor(td)
        for key, value in labels.items():
            td.set(f"teacher_{key}", value)
        return td


def teacher_steps(env: PackingEnv, teacher: TensorDictModuleBase, episodes: int,
                  keys: list[str], steps_per_batch: int = 8,
                  actor: TensorDictModuleBase | None = None) -> TensorDictBase:
    """Play ``teacher`` (or ``actor``) on ``env`` until ``episodes`` episodes have ended;
    return the teacher's decisions.

    Args:
        env: the env (any batch size; its rows reset as their episodes end).
        teacher: a policy module writing ``action``.
        episodes: finished episodes to collect (the last batch's extra steps are kept too).
        keys: observation keys to keep (e.g. :func:`rlpack.models.observation_keys`).
        steps_per_batch: env steps per row per collector batch.
        actor: the policy that moves, when not the teacher (DAgger: :class:`TeacherLabels`);
            ``action`` is still the teacher's move at each state it reaches.

    Returns:
        A flat TensorDict ``[T]`` of ``keys``, ``action_mask`` and ``action``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    frames = env.batch_size.numel() * steps_per_batch
    policy = teacher if actor is None else TeacherLabels(actor, teacher)
    label = "action" if actor is None else "teacher_action"
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=-1,
                          auto_register_policy_transforms=False)
    parts, finished = [], 0
    try:
        for batch in collector:
            flat = batch.reshape(-1)
            step = flat.select(*keys, "action_mask").clone()
            step.set("action", flat.get(label).clone())
            parts.append(step)
            finished += int(flat.get(("next", "done")).sum())
            if finished >= episodes:
                break
    finally:
        collector.shutdown()
    return torch.cat(parts)


def check_fit_settings(epochs: int, batch_size: int, lr_decay: float) -> None:
    """Raise ``ValueError`` naming ``epochs`` or ``batch_size`` below 1, or ``lr_decay``
    outside (0, 1]: the settings of :func:`adam_epochs`."""
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs} and {batch_size}")
    if not 0 < lr_decay <= 1:
        raise ValueError(f"lr_decay must be in (0, 1], got {lr_decay}")


def adam_epochs(parameters, data: TensorDictBase, epochs: int, batch_size: int, lr: float,
                lr_decay: float, generator: torch.Generator | None,
                batch_loss: Callable[[TensorDictBase], tuple[Tensor, dict[str, Tensor]]]) -> tuple[dict[str, float], int]:
    """Adam on ``parameters`` over shuffled minibatches of ``data``, ``epochs`` passes, the
    learning rate times ``lr_decay`` after each (a fresh optimiser).

    Args:
        batch_loss: a minibatch -> ``(loss, totals)``; ``totals`` (e.g. the loss times the
            batch size, correct picks) are summed over each epoch.

    Returns:
        The last epoch's summed ``totals`` and the number of updates.

    The settings are the caller's to check first (:func:`check_fit_settings`), before it
    moves or changes anything.
    """
    device = data.device or "cpu"  # the data is where the network is (its callers move it)
    optimizer = torch.optim.Adam(parameters, lr=lr)
    schedule = torch.optim.lr_scheduler.ExponentialLR(optimizer, lr_decay)
    n, updates, sums = data.shape[0], 0, {}
    for _ in range(epochs):
        order = torch.randperm(n, generator=generator).to(device)
        sums = {}
        for start in range(0, n, batch_size):
            loss, totals = batch_loss(data[order[start:start + batch_size]])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            updates += 1
            for key, value in totals.items():
                sums[key] = sums.get(key, 0.0) + value.detach()
        schedule.step()
    return {key: float(value) for key, value in sums.items()}, updates


def fit_policy(net: PackingNet, data: TensorDictBase, epochs: int, batch_size: int = 256,
               lr: float = 1e-3, generator: torch.Generator | None = None,
               lr_decay: float = 1.0, target: str = "action", weight: str | None = None) -> dict[str, float]:
    """Minimise the masked cross-entropy of ``net``'s policy to ``data[target]``.

    Args:
        net: the network (its policy trunk and head are trained in place).
        data: :func:`teacher_steps` output.
        epochs: passes over ``data``.
        batch_size: minibatch size.
        lr: Adam's learning rate (a fresh optimiser: the caller's schedule is untouched).
        generator: shuffling RNG (default: torch's global one).
        lr_decay: the learning rate's factor after each epoch (1 = constant).
        target: ``"action"`` (the teacher's moves, one index a state) or the key of a
            distribution over the actions ``[T, A]`` (a search's visits, ``mcts_policy``),
            fitted as a soft target: ``-sum_a pi(a) log p(a)``.
        weight: the key of a per-state weight ``[T]`` (>= 0): each minibatch's loss is its
            states' cross-entropies weighted by it, over the batch's total weight (e.g.
            more weight where a search departed from the network). ``None``: all equal.

    Returns:
        ``pretrain/loss`` and ``pretrain/accuracy`` (agreement with the teacher: the
        target's most likely action) of the last epoch, ``pretrain/samples``,
        ``pretrain/updates`` and ``pretrain/time_s``.
    """
    check_fit_settings(epochs, batch_size, lr_decay)
    for role, key in (("target", target), ("weight", weight)):
        if key is not None and key not in data.keys():
            raise ValueError(f"fit_policy {role} {key!r} is not a key of the data ({sorted(data.keys())})")
    if weight is not None and (data.get(weight) < 0).any():
        raise ValueError(f"fit_policy weight {weight!r} has negative entries")
    keys = observation_keys(net)
    data = data.to(net.policy_head.weight.device)
    soft = data.get(target).dim() == 2

    def batch_loss(batch: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        logits = masked_logits(net.policy_logits(*(batch.get(k) for k in keys)),
                               batch.get("action_mask"))
        if soft:
            pi = batch.get(target).float()
            log_p = torch.log_softmax(logits.float(), -1).masked_fill(pi == 0, 0.0)  # -inf x 0
            losses = -(pi * log_p).sum(-1)
            wanted = pi.argmax(-1)
        else:
            wanted = batch.get(target).reshape(-1).long()
            losses = torch.nn.functional.cross_entropy(logits.float(), wanted, reduction="none")
        if weight is None:
            loss = losses.mean()
        else:
            w = batch.get(weight).reshape(-1).float()
            loss = (w * losses).sum() / w.sum().clamp_min(1e-12)
        return loss, {"loss": loss * len(wanted), "hits": (logits.argmax(-1) == wanted).sum()}

    t0, n = time.perf_counter(), data.shape[0]
    sums, updates = adam_epochs(net.policy_parameters(), data, epochs, batch_size, lr, lr_decay,
                                generator, batch_loss)
    return {"pretrain/loss": sums["loss"] / n, "pretrain/accuracy": sums["hits"] / n,
            "pretrain/samples": float(n), "pretrain/updates": float(updates),
            "pretrain/time_s": time.perf_counter() - t0}
