"""AlphaGo's RL stage with the seed paper's greedy baseline: a self-critical policy gradient.

Silver et al. 2016 improved their supervised policy network by policy gradient on
the outcomes of its own games before any search. Here an episode's outcome is its
return (packed volume / 10, as the search's ``z``) and the baseline is the seed
paper's: the return of the *greedy* network on the same item sequence (Puche & Lee
2022 score their search against such a run; as a policy-gradient baseline it is the
"self-critical" one of Rennie et al. 2017, also used by Kool et al. 2019 for routing).
:func:`paired_episodes` plays every training sequence once greedily and ``samples``
times sampling the policy, in one batched env; :func:`self_critical_loss` is

    ``L = - mean over sampled episodes of (R - R_greedy) * sum_t log p(a_t | s_t)``.

Both returns come from the same items, so the sequence's difficulty cancels out of
the advantage, and the greedy policy (the one evaluated) is what is being beaten.
Only what the robot sees enters: the sequences are the env's, never looked ahead.

:class:`~rlpack.algorithms.AlphaBPP` runs ``rl_iterations`` such updates after the
supervised warm start (``pretrain_teacher``) and before its search iterations.

Examples:
    >>> from rlpack.data import make_sequences
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.models import from_env
    >>> seqs = make_sequences("cut1", 2, bin_size=(4, 4, 4), size_range=(1, 2))
    >>> net = from_env(PackingEnv(batch_size=1, bin_size=(4, 4, 4), size_range=(1, 2)), "tiny")
    >>> batch, stats = paired_episodes(net, seqs, samples=3, env_kwargs={"bin_size": (4, 4, 4)},
    ...                                generator=torch.Generator().manual_seed(0))
    >>> sorted(stats)
    ['rl/greedy_return', 'rl/sampled_return', 'rl/steps']
    >>> self_critical_loss(net, batch, episodes=2 * 3).shape
    torch.Size([])
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs.utils import step_mdp

from rlpack.data import pad_sequences
from rlpack.envs import PackingEnv
from rlpack.models import PackingNet, masked_logits, observation_keys

__all__ = ["BASELINES", "paired_episodes", "self_critical_loss"]

#: what a sampled episode's return is scored against: the greedy run on its sequence
#: (the seed paper's baseline), or the mean of the other sampled runs on it (the
#: leave-one-out baseline of Kool et al. 2019, "Buy 4 REINFORCE samples, get a
#: baseline for free"; needs samples >= 2)
BASELINES = ("greedy", "samples")


def paired_episodes(net: PackingNet, sequences: Sequence[Tensor], samples: int,
                    env_kwargs: dict[str, Any], generator: torch.Generator,
                    return_scale: float = 10.0,
                    baseline: str = "greedy") -> tuple[TensorDictBase, dict[str, float]]:
    """Play each sequence greedily once and ``samples`` times sampled; keep the sampled steps.

    Args:
        net: the policy network (run without gradients here).
        sequences: ``S`` item sequences (``LongTensor[T, 3]`` each).
        samples: sampled episodes per sequence.
        env_kwargs: :class:`~rlpack.envs.PackingEnv` settings (bin, b, k, rules, device).
        generator: the sampling RNG (on the env's device).
        return_scale: returns are ``packed_volume / (bin volume / return_scale)``.
        baseline: one of :data:`BASELINES`: ``"greedy"`` (the sequence's greedy
            return) or ``"samples"`` (the mean return of the sequence's other
            sampled episodes). The greedy episode is played either way (its return is
            logged).

    Returns:
        ``(batch, stats)``: a flat TensorDict of the sampled episodes' decisions (the
        network's observation keys, ``action_mask``, ``action``, ``episode`` (its env
        row: sequence ``episode // (1 + samples)``) and ``advantage`` = that episode's
        return minus its baseline) and the mean greedy and sampled returns and the
        number of env steps.
    """
    if samples < 1 or not sequences:
        raise ValueError(f"need samples >= 1 and at least one sequence, got {samples} and "
                         f"{len(sequences)}")
    if baseline not in BASELINES or (baseline == "samples" and samples < 2):
        raise ValueError(f"baseline must be one of {BASELINES} ('samples' needs samples >= 2), "
                         f"got {baseline!r} with samples={samples}")
    group = 1 + samples
    rows = [seq for seq in sequences for _ in range(group)]
    env = PackingEnv(batch_size=len(rows), sequences=pad_sequences(rows), **env_kwargs)
    keys = observation_keys(net)
    greedy_row = (torch.arange(len(rows), device=env.device) % group) == 0
    steps, env_steps = [], 0
    with torch.no_grad():
        td = env.reset()
        while not bool(td.get("done").all()):
            mask = td.get("action_mask")
            logits = masked_logits(net.policy_logits(*(td.get(k) for k in keys)), mask)
            sampled = torch.multinomial(logits.softmax(-1), 1, generator=generator).squeeze(-1)
            action = torch.where(greedy_row, logits.argmax(-1), sampled)
            action = torch.where(mask.any(-1), action, 0)
            live = ~td.get("done").reshape(-1)
            env_steps += int(live.sum())
            keep = live & ~greedy_row
            steps.append(td.select(*keys, "action_mask")[keep].clone()
                         .set("action", action[keep]).set("episode", keep.nonzero().squeeze(-1)))
            td = step_mdp(env.step(td.set("action", action)))
    returns = td.get("packed_volume").double().reshape(-1) * return_scale / math.prod(env.bin_size)
    by_group = returns.view(len(sequences), group)
    if baseline == "greedy":
        base = by_group[:, :1]
    else:  # leave-one-out: the mean of the other samples (the greedy column's is unused)
        sampled = by_group[:, 1:]
        base = torch.cat([by_group[:, :1], (sampled.sum(1, keepdim=True) - sampled)
                          / (samples - 1)], 1)
    advantage = (by_group - base).reshape(-1).float()
    batch = torch.cat(steps)
    batch.set("advantage", advantage[batch.get("episode")])
    stats = {"rl/greedy_return": float(by_group[:, 0].mean()),
             "rl/sampled_return": float(by_group[:, 1:].mean()), "rl/steps": float(env_steps)}
    return batch, stats


def self_critical_loss(net: PackingNet, batch: TensorDictBase, episodes: int) -> Tensor:
    """``- sum (advantage * log p(action)) / episodes`` over the decisions of ``batch``.

    Args:
        net: the policy network (gradients flow into its policy trunk and head).
        batch: :func:`paired_episodes` output.
        episodes: the number of sampled episodes in ``batch`` (the mean is per episode).

    Decisions of episodes whose advantage is exactly 0 (with the greedy baseline often
    a third of them) are left out of the forward and backward passes: their term is zero.
    """
    batch = batch[batch.get("advantage") != 0]  # the rest add exactly 0 to loss and gradient
    logits = masked_logits(net.policy_logits(*(batch.get(k) for k in observation_keys(net))),
                           batch.get("action_mask"))
    log_p = logits.log_softmax(-1).gather(-1, batch.get("action").long()[:, None]).squeeze(-1)
    return -(batch.get("advantage") * log_p).sum() / episodes
