"""Planners: the batched MCTS of the seed paper, its trees, leaf evaluation and item models.

* :mod:`~rlpack.planners.tree`: preallocated tree arrays (mctx's layout) and PUCT steps.
* :mod:`~rlpack.planners.mcts`: :class:`MCTS`, the TorchRL policy module.
* :mod:`~rlpack.planners.kernels`: the same search compiled with numba (heuristic rollouts).
* :mod:`~rlpack.planners.rollout`: the env as a model, rollout policies, value networks.
* :mod:`~rlpack.planners.items`: what non-oracle simulations assume about hidden items.

:func:`make_mcts` is the builder the policy registry and the evaluation recipe use.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, generator="cut2", seed=0)
    >>> planner = make_mcts(env, simulations=8, rollout_policy="first-fit", seed=0)
    >>> planner(env.reset())["action"].shape
    torch.Size([2])
"""

from __future__ import annotations

import os

from .items import ItemModel, SequenceTails
from .mcts import MCTS, VALUE_FILE_LEAVES
from .tree import Tree, empty_tree

__all__ = ["ItemModel", "MCTS", "SequenceTails", "Tree", "VALUE_FILE_LEAVES", "empty_tree", "make_mcts"]


def make_mcts(env, simulations: int = 100, rollout_policy: str | None = "first-fit",
              oracle: bool = False, checkpoint: str | os.PathLike | None = None, seed: int = 0,
              leaf_eval: str = "rollout", item_data: str | os.PathLike | None = None,
              item_tails: bool = False, value_checkpoint: str | os.PathLike | None = None,
              **kwargs) -> MCTS:
    """Build an :class:`MCTS` planner for ``env``, optionally with a trained network.

    Args:
        env: the :class:`~rlpack.envs.PackingEnv` it will plan in.
        simulations: simulations per decision.
        rollout_policy: a heuristic name (``"first-fit"``, ...), or ``"prior"`` / None to
            sample rollouts from the checkpoint's policy network (the paper's setting).
        oracle: let simulations see the true future items (label results as oracle).
        checkpoint: a network checkpoint (:func:`rlpack.models.load_network`): its policy
            is the prior (and the baseline, greedily, for ``"prior"`` rollouts) and its
            value head serves ``leaf_eval="value"``.
        seed: the planner's random seed.
        leaf_eval: ``"rollout"``, ``"value"`` (the checkpoint's value head),
            ``"utilization"`` or ``"mixed"`` (both need ``value_checkpoint``; see :class:`MCTS`).
        item_data: a *training* sequence file whose item frequencies become the hidden
            item model (default: uniform over the env's size range).
        item_tails: continue ``item_data``'s sequences from the volume seen
            (:class:`SequenceTails`) instead of drawing i.i.d. by their frequencies.
        value_checkpoint: a value file (``recipes/fit_value.py``; :func:`rlpack.models.load_value_network`):
            its value network, trained on the final utilisation, scores the leaves of
            ``leaf_eval="utilization"`` (and half of ``"mixed"``'s, by default); the prior
            and rollouts stay ``checkpoint``'s.
        **kwargs: other :class:`MCTS` arguments (``c_puct``, ``dirichlet_alpha``, ...).

    Raises:
        ValueError: a network-only setting without a checkpoint, ``leaf_eval="utilization"``
            or ``"mixed"`` without a ``value_checkpoint`` of that target, or a ``value_checkpoint`` with
            another leaf evaluation.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> make_mcts(PackingEnv(), simulations=4).oracle
        False
    """
    prior_net = value_net = None
    if checkpoint is not None:
        from rlpack.models import load_network, make_policy_value

        net = load_network(checkpoint, bin_size=tuple(env.bin_size))  # a 10x10 net acts at any size
        prior_net, value_net = make_policy_value(net)
    if rollout_policy in (None, "prior", "network"):
        if prior_net is None:
            raise ValueError("rollouts from the network ('prior') need a checkpoint")
        rollout_policy = "prior"
    if (leaf_eval in VALUE_FILE_LEAVES) != (value_checkpoint is not None):
        raise ValueError(f"leaf_eval in {VALUE_FILE_LEAVES} and value_checkpoint go together, got "
                         f"leaf_eval={leaf_eval!r}, value_checkpoint={value_checkpoint!r}")
    if value_checkpoint is not None:
        from rlpack.models import load_value_network, make_policy_value

        value_net = make_policy_value(load_value_network(value_checkpoint,
                                                         bin_size=tuple(env.bin_size)))[1]
    if leaf_eval == "value" and value_net is None:
        raise ValueError("leaf_eval='value' needs a checkpoint with a value network")
    if item_tails and item_data is None:
        raise ValueError("item_tails continues training sequences: name them with item_data")
    if item_data is not None and "item_model" not in kwargs:
        from rlpack.data import load_sequences

        seqs = load_sequences(item_data, bin_size=tuple(env.bin_size))
        model = SequenceTails if item_tails else ItemModel.empirical
        kwargs["item_model"] = model(seqs, name=os.path.basename(os.fspath(item_data)))
    return MCTS(env, simulations=simulations, rollout_policy=rollout_policy, prior_net=prior_net,
                value_net=value_net if leaf_eval != "rollout" else None, leaf_eval=leaf_eval,
                oracle=oracle, seed=seed, **kwargs)
