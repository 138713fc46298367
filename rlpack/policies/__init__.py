"""Packing policies by name: the heuristics, a trained network, the MCTS planner.

``make_policy(name, env, **kwargs)`` builds a TorchRL policy module for an env: it
reads the env's observation keys and writes ``action``. ``"network"`` loads a
checkpoint (``checkpoint=PATH``, greedy by default); ``"ensemble"`` several
(``checkpoints=[PATH, ...]``: the greedy move of their mean log-policy); ``"mcts"`` builds
:func:`rlpack.planners.make_mcts` (``simulations``, ``rollout_policy``, ``oracle``,
``checkpoint``, ...). Add your own with :func:`register_policy`.

This module is the one home of the name registry. The heuristics it lists live in
:mod:`rlpack.heuristics`, which the planner's rollouts import directly, so the
planners never import this package (no import circle).

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, buffer_size=3, generator="cut2", seed=0)
    >>> policy = make_policy("first-fit", env)
    >>> "action" in policy(env.reset()).keys()
    True
"""

from __future__ import annotations

from typing import Callable

from rlpack.heuristics import (
    HEURISTICS,
    BestScore,
    BoundaryRule,
    Dube2006,
    FirstFit,
    HeightmapMin,
    Heuristic,
    OnlineBPH,
    PlacementFeatures,
    RandomFeasible,
    lexicographic_argmin,
)

__all__ = [
    "BEST_HEURISTIC",
    "BestScore",
    "BoundaryRule",
    "Dube2006",
    "FirstFit",
    "HEURISTICS",
    "HeightmapMin",
    "Heuristic",
    "OnlineBPH",
    "POLICIES",
    "PlacementFeatures",
    "RandomFeasible",
    "lexicographic_argmin",
    "make_policy",
    "register_policy",
]

#: the strongest heuristic here (the recipe's default)
BEST_HEURISTIC = "best"


def _network(env, checkpoint: str | None = None, mode: str = "greedy", seed: int = 0,
             average_symmetries: bool = False):
    """A trained network acting alone (no search): argmax (or sampled) masked logits, of
    one view or (``average_symmetries``) averaged over the bin's symmetric views."""
    if checkpoint is None:
        raise ValueError("policy 'network' needs a checkpoint (--checkpoint PATH)")
    from rlpack.models import NetworkPolicy

    return NetworkPolicy.from_checkpoint(checkpoint, device=env.device, mode=mode, seed=seed,
                                         bin_size=tuple(env.bin_size),
                                         average_symmetries=average_symmetries)  # trained at another size: moved


def _ensemble(env, checkpoints: list | None = None):
    """Several trained networks acting as one: the greedy move of their mean masked
    log-policy (:class:`rlpack.models.EnsemblePolicy`)."""
    if not checkpoints or isinstance(checkpoints, str):
        raise ValueError("policy 'ensemble' needs a list of checkpoints "
                         "(--policy-kwargs '{\"checkpoints\": [PATH, PATH]}')")
    from rlpack.models import EnsemblePolicy
    from rlpack.models.checkpoint import check_network_fits

    policy = EnsemblePolicy.from_checkpoints(checkpoints, device=env.device,
                                             bin_size=tuple(env.bin_size))
    for net, path in zip(policy.nets, checkpoints):
        check_network_fits(net.shape, env, path)
    return policy


def _mcts(env, **kwargs):
    """The batched MCTS planner (imported lazily: numba kernels compile on first use)."""
    from rlpack.planners import make_mcts

    return make_mcts(env, **kwargs)


#: name -> builder ``(env, **kwargs) -> policy module``
POLICIES: dict[str, Callable] = {name: cls.from_env for name, cls in HEURISTICS.items()}
POLICIES["network"] = _network
POLICIES["ensemble"] = _ensemble
POLICIES["mcts"] = _mcts


def register_policy(name: str, builder: Callable, *, overwrite: bool = False) -> None:
    """Add a policy builder ``builder(env, **kwargs) -> TensorDictModuleBase`` under ``name``.

    Examples:
        >>> register_policy("dblf", FirstFit.from_env)
        >>> "dblf" in POLICIES
        True
        >>> del POLICIES["dblf"]
    """
    if name in POLICIES and not overwrite:
        raise ValueError(f"a policy named {name!r} is already registered")
    POLICIES[name] = builder


def make_policy(name: str, env, **kwargs):
    """Build the policy ``name`` for ``env`` (its bin, buffer, rotations and rules).

    Args:
        name: a key of :data:`POLICIES` (``random``, ``first-fit``, ``dube2006``,
            ``heightmap-min``, ``boundary-rule``, ``onlinebph``, ``best``, ...).
        env: the :class:`rlpack.envs.PackingEnv` it will act in.
        **kwargs: passed to the builder (e.g. ``seed`` for ``random``,
            ``weights`` for ``best``).

    Raises:
        ValueError: unknown name (the message lists the known ones), or arguments the
            policy does not take (e.g. a checkpoint for a heuristic).
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known policies: {sorted(POLICIES)}")
    try:
        return POLICIES[name](env, **kwargs)
    except TypeError as error:  # a wrong keyword: say which policy refused it
        raise ValueError(f"policy {name!r} does not take these arguments {sorted(kwargs)}: "
                         f"{error}") from None
