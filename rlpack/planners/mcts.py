"""MCTS: the seed paper's AlphaGo-style planner as a batched TorchRL policy module.

For each of the ``N`` rows of an env TensorDict the planner grows one search
tree (:mod:`rlpack.planners.tree`) with ``simulations`` simulations and writes:

    action          [N]     int64, the root action with the most visits (or sampled
                            at ``temperature``)
    mcts_policy     [N, A]  float32, the root visit distribution (the action mask's layout)
    root_value      [N]     float32, the root's mean score in [-1, 1]
    baseline_return [N]     float32, the baseline's episode return (reward units; the
                            mean over the simulations' draws when paired)

One simulation, all trees together: descend from the root by PUCT over the
actions feasible in the simulated state, re-stepping the env's own transition
from the root state (so nodes are keyed by action paths: open-loop, which is
what lets every simulation draw fresh hidden items); add one node; evaluate it
by a rollout to the end of the episode (or a value network); back the score up.

Scores (Puche & Lee 2022, "Algorithm"): before searching, the greedy baseline
policy (the heuristic, or the argmax of the prior network) plays the rest of
the episode once; a simulation's score is ``(episode return - baseline
return) / 10`` in ``[-1, 1]`` (rewards sum to at most 10). The baseline starts
from the current state, so a positive ``Q`` means "better than the baseline
from here". In non-oracle mode each simulation is scored against the baseline
played on that simulation's own drawn items (``paired_baseline``). A TensorDict
key ``episode_baseline`` (reward units, per row), when present, is used instead
(the paper's one baseline per sequence; the planner never writes that key, so a
``step_mdp`` that carries its outputs forward cannot switch it on by accident).

Knowledge (the paper's "known" vs "stochastic" sequences, section "Ablation
study"): with ``oracle=False`` (default) the planner reads only what the robot
sees (``height_map``, ``buffer``, ``lookahead``, ``action_mask``, counters and
``cursor``, a count) and every later item is drawn from an
:class:`~rlpack.planners.items.ItemModel`, fresh per simulation (a simulated
stream never ends before the bin is full: the stream's length is hidden too).
``oracle=True`` reads the env's hidden ``sequence``; label such results as oracle.
``worlds=W`` instead determinizes: ``W`` trees a row, each with one draw for all its
simulations, their roots merged (perfect-information Monte Carlo).

Memory: the tree is ``[N, S+1, A]`` per children field (about 20 bytes an entry:
N=64, S=100, b=3, k=1 is ~80 MB), allocated once and reused by later calls.

Priors: a network writing ``logits`` (softmax over feasible actions), or, with
no network, uniform over feasible actions plus ``heuristic_prior`` of the mass
on the baseline heuristic's action. Optional Dirichlet noise at the root.

Two backends compute the same search: ``"numba"`` (:mod:`~rlpack.planners.kernels`,
heuristic rollouts and priors, named rules) and ``"torch"`` (any policy modules
and networks, batched calls). ``"auto"`` picks numba when it can.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, buffer_size=2, generator="rs", seed=0)
    >>> planner = MCTS(env, simulations=16, rollout_policy="first-fit", seed=0)
    >>> td = planner(env.reset())
    >>> td["mcts_policy"].shape, bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    (torch.Size([2, 200]), True)
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from rlpack.envs import core
from rlpack.envs.rules import rule_name

from . import kernels
from .halving import considered_mask, halving_action, halving_select, row_schedules
from .items import ItemModel, hidden_count, seen_volume, simulated_sequence, visible_sequence
from .rollout import EnvModel, LogitsPolicy, make_rollout_policy, masked_logits, rollout, value_scores
from .tree import (Tree, backward, empty_tree, expand, guarded_action, merge_worlds, reset_tree,
                   root_action, root_policy, select_action)

OBSERVATION_KEYS = ("height_map", "buffer", "action_mask", "packed_items", "packed_volume", "cursor")
HIDDEN_KEYS = ("sequence", "buffer_index", "sequence_id")
LEAF_EVALS = ("rollout", "value", "utilization", "mixed")
#: the leaf evaluations that read a final-utilisation value (``recipes/fit_value.py``); their
#: baselines hold the root's estimate, so they take no paired baseline
VALUE_FILE_LEAVES = ("utilization", "mixed")


class MCTS(TensorDictModuleBase):
    """Batched PUCT tree search over a :class:`~rlpack.envs.PackingEnv`, one tree per row.

    Args:
        env: the env whose configuration (bin, buffer, rotations, lookahead, rules)
            the search models; rows of any TensorDict of that configuration can be searched.
        simulations: simulations per decision ``S``.
        rollout_policy: a heuristic name (``"first-fit"``, ... see
            :data:`rlpack.heuristics.HEURISTICS`), a policy module writing ``action``, or
            ``"prior"`` (actions sampled from ``prior_net``, the paper's default).
        rollout_temperature: ``"prior"`` rollouts sample ``softmax(logits / T)``
            (1 = the paper's; 0 = greedy rollouts, only the drawn items vary).
        prior_net: module writing ``logits [N, A]`` from observation keys, or None.
        prior_temperature: the network's prior is ``softmax(logits / T)``. With greedy
            rollouts and the paired greedy baseline, the prior's top action scores
            exactly 0 at its first visits, as do unvisited actions, so PUCT visits an
            alternative ``a`` only once the top action's count passes ``p(top) / p(a)``;
            ``T > 1`` flattens the prior and lets more alternatives be tried.
        value_net: module writing ``state_value``; read when ``leaf_eval`` is not ``"rollout"``.
        leaf_eval: how a new leaf is scored: ``"rollout"`` (the paper's: play
            ``rollout_policy`` to the end), ``"value"`` (the paper's ablation: ``value_net``
            gives the score against the baseline directly, as the search loop's ``z``
            trains it), or ``"utilization"`` (``value_net`` estimates the utilisation the
            episode ends at, :mod:`rlpack.algorithms.value_fit`; a leaf scores that
            estimate minus the root's, and the baseline is the root's estimate: no
            rollouts at all), or ``"mixed"`` (AlphaGo's: a leaf's final volume is
            ``(1 - leaf_mix)`` x the value estimate + ``leaf_mix`` x one rollout's, and
            the baseline mixes the root's estimate and the baseline's rollout alike).
        leaf_mix: ``"mixed"`` only: the rollout's weight (Silver et al. 2016's lambda,
            best at 0.5 in their Go study).
        oracle: let simulations see the true rest of the sequence.
        item_model: the distribution of hidden items (non-oracle); default uniform
            over the item types of ``size_range``.
        size_range: ``(min, max)`` side of the default item model; default: the env's
            generator range, else ``(2, 5)``.
        c_puct: exploration constant of PUCT (scores are in [-1, 1]).
        root_selection: ``"puct"`` (the paper's) or ``"halving"``: sequential halving over
            the ``considered_actions`` root actions of highest prior, equal simulations per
            survivor (:mod:`rlpack.planners.halving`); below the root the search stays PUCT.
            Torch backend only.
        considered_actions: ``m`` of ``"halving"``.
        q_scale: ``"halving"`` scores ``log p(a) + q_scale * Q(a)``.
        switch_margin: 0 (the paper's): play the chosen root action. ``> 0`` (greedy
            choice only): play it only if its root ``Q`` is at least this much (a share of
            the bin: 0.01 = one point of utilisation) above the ``Q`` of the prior's top
            action, else the prior's top action (:func:`~rlpack.planners.tree.guarded_action`).
        switch_cap: ``None`` (the paper's): no cap. A share of the bin: the chosen root action
            is played only if its ``Q`` is less than this much above the prior top's, else
            the prior's top action (greedy choice only; with ``switch_margin``, both hold).
        heuristic_prior: without ``prior_net``, prior mass on the baseline heuristic's action.
        dirichlet_alpha: root Dirichlet noise concentration (0 = no noise).
        dirichlet_fraction: weight of the noise in the root prior.
        temperature: 0 = most visited root action; > 0 samples ``visits^(1/T)``.
        paired_baseline: non-oracle only: score each simulation against the baseline
            played on that simulation's own drawn items (common random numbers), not
            on one separate draw. Costs one more rollout per simulation; it removes
            the luck of the draw from the comparison between actions. Not with
            ``leaf_eval="utilization"`` or ``"mixed"``, whose baselines hold the root's estimate.
        rollouts_per_leaf: rollouts averaged per new leaf (torch backend).
        worlds: non-oracle only. 0 (default): every simulation draws its own hidden items.
            ``W >= 1``: determinized search (perfect-information Monte Carlo, Ginsberg
            2001): ``W`` trees per decision, each searching one draw of the hidden items
            with ``simulations // W`` simulations, so the actions of a tree are compared on
            the same future; the trees' root visits are summed, their root values and
            baselines averaged (:func:`~rlpack.planners.tree.merge_worlds`).
        backend: ``"auto"``, ``"numba"`` or ``"torch"``. The torch search keeps its
            states and trees on the env's device (a GPU too: no copies to the host but
            the loop-control scalars); the compiled (numba) search runs on the CPU.
        seed: seed of the planner's random stream (hidden items, noise, sampling; on a
            GPU, a second generator there, from the same seed, samples rollouts and
            root actions).
        logits_key, value_key: output keys of the networks.
        network_dtype: run the networks under ``torch.autocast`` with this dtype
            (``torch.bfloat16`` is several times faster on CPUs with AMX/AVX-512 BF16).
    """

    out_keys = ["action", "mcts_policy", "root_value", "baseline_return"]

    def __init__(
        self,
        env,
        simulations: int = 100,
        rollout_policy: str | TensorDictModuleBase = "first-fit",
        prior_net: TensorDictModuleBase | None = None,
        rollout_temperature: float = 1.0,
        prior_temperature: float = 1.0,
        value_net: TensorDictModuleBase | None = None,
        leaf_eval: str = "rollout",
        leaf_mix: float = 0.5,
        oracle: bool = False,
        item_model: ItemModel | None = None,
        size_range: Sequence[int] | None = None,
        c_puct: float = 0.3,
        root_selection: str = "puct",
        considered_actions: int = 8,
        q_scale: float = 100.0,
        switch_margin: float = 0.0,
        switch_cap: float | None = None,
        heuristic_prior: float = 0.5,
        dirichlet_alpha: float = 0.0,
        dirichlet_fraction: float = 0.25,
        temperature: float = 0.0,
        paired_baseline: bool = True,
        rollouts_per_leaf: int = 1,
        worlds: int = 0,
        backend: str = "auto",
        seed: int = 0,
        logits_key: str = "logits",
        value_key: str = "state_value",
        network_dtype: torch.dtype | None = None,
    ):
        super().__init__()
        if int(simulations) < 1:
            raise ValueError(f"simulations must be >= 1, got {simulations!r}")
        if leaf_eval not in LEAF_EVALS:
            raise ValueError(f"leaf_eval must be one of {LEAF_EVALS}, got {leaf_eval!r}")
        if not 0.0 <= float(leaf_mix) <= 1.0:
            raise ValueError(f"leaf_mix must be in [0, 1], got {leaf_mix!r}")
        if leaf_eval != "rollout" and value_net is None:
            raise ValueError(f"leaf_eval={leaf_eval!r} needs a value_net")
        if not float(prior_temperature) > 0:
            raise ValueError(f"prior_temperature must be > 0, got {prior_temperature!r}")
        if float(prior_temperature) != 1.0 and prior_net is None:
            raise ValueError("prior_temperature needs a prior_net (it scales the network's logits)")
        if rollout_policy == "prior" and prior_net is None:
            raise ValueError("rollout_policy='prior' needs a prior_net")
        if not 0.0 <= float(heuristic_prior) <= 1.0:
            raise ValueError(f"heuristic_prior must be in [0, 1], got {heuristic_prior!r}")
        if float(c_puct) < 0 or float(temperature) < 0 or float(dirichlet_alpha) < 0:
            raise ValueError("c_puct, temperature and dirichlet_alpha must be >= 0")
        if not 0.0 <= float(dirichlet_fraction) <= 1.0:
            raise ValueError(f"dirichlet_fraction must be in [0, 1], got {dirichlet_fraction!r}")
        if int(rollouts_per_leaf) < 1:
            raise ValueError(f"rollouts_per_leaf must be >= 1, got {rollouts_per_leaf!r}")
        if int(worlds) < 0 or int(worlds) > int(simulations) or (int(worlds) and oracle):
            raise ValueError(f"worlds must be 0 or in [1, simulations={simulations}], and 0 with "
                             f"oracle=True (an oracle sees the one true future); got {worlds!r}")
        if root_selection not in ("puct", "halving"):
            raise ValueError(f"root_selection must be 'puct' or 'halving', got {root_selection!r}")
        if int(considered_actions) < 1 or not float(q_scale) >= 0:
            raise ValueError(f"need considered_actions >= 1 and q_scale >= 0, got "
                             f"{considered_actions!r}, {q_scale!r}")
        if not float(switch_margin) >= 0 or (float(switch_margin) and float(temperature)):
            raise ValueError(f"switch_margin must be >= 0, and 0 when temperature > 0 (it guards "
                             f"the greedy choice); got {switch_margin!r} at temperature {temperature!r}")
        if switch_cap is not None and (not float(switch_cap) > float(switch_margin) or float(temperature)):
            raise ValueError(f"switch_cap must be None or above switch_margin ({switch_margin!r}), and "
                             f"None when temperature > 0; got {switch_cap!r} at temperature {temperature!r}")
        if root_selection == "halving" and backend == "numba":
            raise ValueError("root_selection='halving' runs on the torch backend only")
        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")

        self.bin_size = tuple(env.bin_size)
        self.rotations = int(env.rotations)
        self.buffer_size = int(env.buffer_size)
        self.lookahead = int(env.lookahead)
        self.rules = env.rules
        self.num_actions = int(env.num_actions)
        self.simulations = int(simulations)
        self.worlds = int(worlds)
        #: simulations of one tree: all of them, or a world's share
        self.tree_simulations = self.simulations // self.worlds if self.worlds else self.simulations
        self.leaf_eval = leaf_eval
        self.leaf_mix = float(leaf_mix)
        self.oracle = bool(oracle)
        self.c_puct = float(c_puct)
        self.root_selection = root_selection
        self.considered_actions = int(considered_actions)
        self.q_scale = float(q_scale)
        self.switch_margin = float(switch_margin)
        self.switch_cap = math.inf if switch_cap is None else float(switch_cap)
        self.heuristic_prior = float(heuristic_prior)
        self.dirichlet_alpha = float(dirichlet_alpha)
        self.dirichlet_fraction = float(dirichlet_fraction)
        self.temperature = float(temperature)
        self.prior_temperature = float(prior_temperature)
        self.paired_baseline = bool(paired_baseline)
        self.rollouts_per_leaf = int(rollouts_per_leaf)
        self.logits_key = logits_key
        self.value_key = value_key
        self.network_dtype = network_dtype
        self.seed = int(seed)
        self.generator = torch.Generator()
        self.generator.manual_seed(self.seed)

        if item_model is None:
            if size_range is None:
                size_range = getattr(env.source, "kwargs", {}).get("size_range", (2, 5))
            item_model = ItemModel.uniform(size_range)
        self.item_model = item_model

        self.prior_net = prior_net
        self.value_net = value_net
        self.rollout_name = rollout_policy if isinstance(rollout_policy, str) else None
        can_compile = (kernels.available() and self.rollout_name in kernels.HEURISTIC_IDS
                       and isinstance(self.rules, str) and self.rules in kernels.RULE_IDS
                       and prior_net is None and leaf_eval == "rollout" and self.rollouts_per_leaf == 1
                       and root_selection == "puct")
        if backend == "numba" and not can_compile:
            raise ValueError(
                "backend='numba' needs numba, a rollout heuristic in "
                f"{sorted(kernels.HEURISTIC_IDS)}, a named rule in {sorted(kernels.RULE_IDS)}, no "
                "prior network, rollout leaf evaluation and rollouts_per_leaf=1")
        self.backend = "numba" if (backend != "torch" and can_compile) else "torch"
        # where the search's states and trees live: the env's device, or the CPU for numba
        self.device = torch.device("cpu" if self.backend == "numba" else (env.device or "cpu"))
        self.device_generator = self.generator
        if self.device.type != "cpu":
            self.device_generator = torch.Generator(device=self.device)
            self.device_generator.manual_seed(self.seed)

        self.model = EnvModel(env, device=self.device)
        self._workspace: Tree | None = None  # the last search's tree, reused by the next
        self._stream_length = 0  # T' of the current search's simulated streams (see _streams)
        if rollout_policy == "prior":
            self.rollout_policy = LogitsPolicy(prior_net, sample=True, generator=self.device_generator,
                                               logits_key=logits_key, autocast=network_dtype,
                                               temperature=rollout_temperature)
            self.baseline_policy = LogitsPolicy(prior_net, sample=False, logits_key=logits_key,
                                                autocast=network_dtype)
        else:
            self.rollout_policy = make_rollout_policy(rollout_policy, env)
            self.baseline_policy = self.rollout_policy

        self.in_keys = list(OBSERVATION_KEYS) + (["lookahead"] if self.lookahead else [])
        if self.oracle:
            self.in_keys += list(HIDDEN_KEYS)

    # ------------------------------------------------------------------ public
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims != 1:
            raise ValueError(f"MCTS expects a TensorDict with one batch dimension [N], "
                             f"got batch_size {tuple(tensordict.batch_size)}")
        missing = [k for k in self.in_keys if k not in tensordict.keys()]
        if missing:
            raise ValueError(f"MCTS needs the keys {missing} in the TensorDict"
                             + (" (oracle=True reads the hidden state keys)" if self.oracle else ""))
        mask = tensordict.get("action_mask")
        if mask.shape[-1] != self.num_actions:
            raise ValueError(f"action_mask has {mask.shape[-1]} actions; this planner was built "
                             f"for {self.num_actions}")
        N = mask.shape[0]
        live = mask.any(-1)
        if "done" in tensordict.keys():
            live = live & ~tensordict.get("done").reshape(N)
        home = mask.device
        action = torch.zeros(N, dtype=torch.long, device=home)
        policy = torch.zeros(N, self.num_actions, dtype=torch.float32, device=home)
        value = torch.zeros(N, dtype=torch.float32, device=home)
        baseline = torch.zeros(N, dtype=torch.float32, device=home)
        rows = live.nonzero().squeeze(-1)  # the decision's one read-back (the live rows)
        if rows.numel():
            keys = self.in_keys + [k for k in ("episode_baseline", "placed_item", "placed_size",
                                               "placed_position") if k in tensordict.keys()]
            td = tensordict.select(*keys)
            with torch.no_grad():
                tree, base_volume = self.search(td if rows.numel() == N else td[rows])
            V = float(np.prod(self.bin_size))
            if self.root_selection == "halving" and self.temperature == 0:
                chosen = halving_action(tree, self._considered(tree, mask[rows]), self.q_scale)
            else:
                chosen = root_action(tree, self.temperature, self.device_generator)
            if self.switch_margin or self.switch_cap < math.inf:
                chosen = guarded_action(tree, chosen, self.switch_margin, self.switch_cap)
            action[rows] = chosen.to(home)
            policy[rows] = root_policy(tree).to(home)
            value[rows] = tree.node_values[:, 0].float().to(home)
            baseline[rows] = (base_volume * (10.0 / V)).float().to(home)
        tensordict.set("action", action)
        tensordict.set("mcts_policy", policy)
        tensordict.set("root_value", value)
        tensordict.set("baseline_return", baseline)
        return tensordict

    def search(self, td: TensorDictBase) -> tuple[Tree, Tensor]:
        """Run the search on live rows ``td [R]``; return the tree and the baseline volume ``[R]``.

        The tree's memory is reused by the next call of this planner (copy it to keep it).
        """
        if self.worlds:  # each row's W worlds are W consecutive rows of the search
            td = td[torch.arange(td.shape[0]).repeat_interleave(self.worlds)]
        root = self._root_state(td)
        visible, hidden_from, draws = self._streams(td, root)
        R = root.shape[0]
        tree = self._tree(R)
        if self.backend == "numba":
            base_volume, base_first = self._baseline_numba(root, visible, hidden_from, draws)
        else:
            base_volume, base_first = self._baseline_torch(root, visible, hidden_from, draws)
        V = float(np.prod(self.bin_size))
        paired = (self.paired_baseline and not self.oracle and not self.worlds
                  and self.leaf_eval not in VALUE_FILE_LEAVES)  # a world's baseline is already on its draw
        if "episode_baseline" in td.keys():
            greedy = base_volume
            base_volume = td.get("episode_baseline").reshape(R).double().to(self.device) * (V / 10.0)
            tree.node_values[:, 0] = (greedy - base_volume) / V
            paired = False
        tree.children_prior[:, 0] = self._root_prior(root, base_first)
        search = self._search_numba if self.backend == "numba" else self._search_torch
        paired_volume = search(tree, root, visible, hidden_from, draws, base_volume,
                               base_first if paired else None)
        if paired:  # report the baseline's mean return over the simulations' streams
            base_volume = (base_volume + paired_volume) / (self.tree_simulations + 1)
        if self.worlds:
            tree = merge_worlds(tree, self.worlds)
            base_volume = base_volume.reshape(-1, self.worlds).mean(-1)
        return tree, base_volume

    def _considered(self, tree: Tree, root_mask: Tensor) -> Tensor:
        """"halving": the root's considered actions ``[R, A]``, a pure function of the root's
        prior and feasibility, so the search and the decision compute the same set."""
        return considered_mask(tree.children_prior[:, 0], root_mask.to(self.device),
                               self.considered_actions)

    # ------------------------------------------------------------------ set-up
    def _tree(self, rows: int) -> Tree:
        """An empty tree for ``rows`` trees, reusing the last one's memory when it fits."""
        tree = self._workspace
        if tree is None or tree.node_visits.shape[0] != rows:
            tree = empty_tree(rows, self.tree_simulations, self.num_actions, self.device)
            self._workspace = tree
            return tree
        return reset_tree(tree)

    def _root_state(self, td: TensorDictBase) -> TensorDictBase:
        """The root states the search may use: observation keys (plus hidden ones if oracle)."""
        R = td.shape[0]
        dev = self.device
        state = {k: td.get(k).to(dev) for k in OBSERVATION_KEYS}
        state["done"] = torch.zeros(R, 1, dtype=torch.bool, device=dev)
        for key, shape, fill in (("placed_item", (R,), -1), ("placed_size", (R, 3), 0),
                                 ("placed_position", (R, 3), 0)):
            state[key] = (td.get(key).to(dev) if key in td.keys()
                          else torch.full(shape, fill, dtype=torch.long, device=dev))
        if self.lookahead:
            state["lookahead"] = td.get("lookahead").to(dev)
        if self.oracle:
            for k in HIDDEN_KEYS:
                state[k] = td.get(k).to(dev)
        else:  # placeholders: the search never needs the hidden bookkeeping
            state["buffer_index"] = torch.full((R, self.buffer_size), -1, dtype=torch.long, device=dev)
            state["sequence_id"] = torch.zeros(R, dtype=torch.long, device=dev)
        return TensorDict(state, batch_size=[R], device=dev)

    def _streams(self, td: TensorDictBase, root: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """Visible items ``[R, T, 3]``, first hidden position ``[R]``, draws ``[R, S+1, M]`` int16."""
        R = root.shape[0]
        cursor = root.get("cursor")
        if self.oracle:
            visible = root.get("sequence").long()
            hidden_from = torch.full((R,), visible.shape[1], dtype=torch.long, device=self.device)
            draws = torch.full((R, self.tree_simulations + 1, 0), -1, dtype=torch.int16, device=self.device)
            self._stream_length = visible.shape[1]
            return visible, hidden_from, draws
        hidden_from = cursor + self.lookahead
        length = int(hidden_from.max())
        visible = visible_sequence(root.get("lookahead") if self.lookahead else None, cursor, length)
        M = hidden_count(self.bin_size, root.get("packed_volume"), self.item_model,
                         extra=self.buffer_size)
        draws = self.item_model.sample_hidden((R, 1 if self.worlds else self.tree_simulations + 1, M),
                                              seen_volume(root), generator=self.generator)
        if self.worlds:  # one draw a tree: its baseline and every simulation play the same future
            draws = draws.expand(R, self.tree_simulations + 1, M)
        self._stream_length = max(visible.shape[1], length + M)  # the same for every simulation
        return visible, hidden_from, draws.to(self.device)

    def _stream_td(self, root: TensorDictBase, visible: Tensor, hidden_from: Tensor, draws: Tensor,
                   sim: int) -> TensorDictBase:
        """Root states holding the stream of simulation ``sim`` (0 = the baseline's)."""
        td = root.clone(False)
        td.set("sequence", simulated_sequence(visible, hidden_from, draws[:, sim], self.item_model,
                                              self._stream_length))
        return td

    def _root_prior(self, root: TensorDictBase, heuristic_action: Tensor) -> Tensor:
        prior = self._prior(root, heuristic_action)
        if self.dirichlet_alpha > 0 and self.dirichlet_fraction > 0:
            mask = root.get("action_mask")
            seed = int(torch.randint(0, 2**62, (1,), generator=self.generator))
            gamma = np.random.default_rng(seed).gamma(self.dirichlet_alpha, size=tuple(mask.shape))
            noise = torch.from_numpy(gamma).to(mask.device) * mask
            noise = noise / noise.sum(-1, keepdim=True).clamp(min=1e-300)
            prior = (1 - self.dirichlet_fraction) * prior + self.dirichlet_fraction * noise
        return prior

    def _prior(self, states: TensorDictBase, heuristic_action: Tensor | None) -> Tensor:
        """Prior ``[R, A]`` float64 at ``states``: the network's, or uniform + heuristic share."""
        mask = states.get("action_mask")
        if self.prior_net is not None:
            logits = masked_logits(self.prior_net, states, self.logits_key, self.network_dtype)
            return torch.softmax(logits.double() / self.prior_temperature, -1).nan_to_num(0.0)
        if heuristic_action is None:
            heuristic_action = self.baseline_policy(states.clone(False)).get("action")
        count = mask.sum(-1, keepdim=True).clamp(min=1)
        prior = torch.where(mask, (1.0 - self.heuristic_prior) / count.double(), 0.0)
        rows = torch.arange(mask.shape[0], device=mask.device)
        prior[rows, heuristic_action] += self.heuristic_prior
        return prior

    # ---------------------------------------------------------------- torch path
    def _baseline_torch(self, root, visible, hidden_from, draws) -> tuple[Tensor, Tensor]:
        td = self._stream_td(root, visible, hidden_from, draws, 0)
        first = self.baseline_policy(td.clone(False)).get("action").clone()
        if self.leaf_eval == "utilization":  # the root's own estimate: no rollout
            V = float(np.prod(self.bin_size))
            return value_scores(self.value_net, td, self.value_key, self.network_dtype) * V, first
        volume = rollout(self.model, td, self.baseline_policy).double()
        if self.leaf_eval == "mixed":
            V = float(np.prod(self.bin_size))
            estimate = value_scores(self.value_net, td, self.value_key, self.network_dtype) * V
            volume = (1.0 - self.leaf_mix) * estimate + self.leaf_mix * volume
        return volume, first

    def _search_torch(self, tree: Tree, root, visible, hidden_from, draws, base_volume,
                      root_first: Tensor | None) -> Tensor:
        R, dev = root.shape[0], self.device
        rows = torch.arange(R, device=dev)
        V = float(np.prod(self.bin_size))
        oracle_stream = self._stream_td(root, visible, hidden_from, draws, 0) if self.oracle else None
        paired_volume = torch.zeros(R, dtype=torch.float64, device=dev)
        halving = self.root_selection == "halving"
        if halving:
            considered = self._considered(tree, root.get("action_mask"))
            schedule = row_schedules(considered.sum(-1), self.tree_simulations)
        for s in range(self.tree_simulations):
            state = oracle_stream.clone(False) if self.oracle else self._stream_td(
                root, visible, hidden_from, draws, s + 1)
            if root_first is not None:  # the baseline on this simulation's stream
                base_volume = rollout(self.model, state, self.baseline_policy).double()
                paired_volume += base_volume
            node = torch.zeros(R, dtype=torch.long, device=dev)
            leaf = torch.zeros(R, dtype=torch.long, device=dev)
            is_new = torch.zeros(R, dtype=torch.bool, device=dev)
            terminal = torch.zeros(R, dtype=torch.bool, device=dev)
            active = torch.ones(R, dtype=torch.bool, device=dev)
            mask = state.get("action_mask")
            # read-backs a tree level (host syncs on a GPU): active.any(), the new rows'
            # indices, and the model's step; masks are applied by index or torch.where
            at_root = True
            while bool(active.any()):
                action = (halving_select(tree, considered, schedule[:, s], self.q_scale)
                          if halving and at_root else select_action(tree, node, mask, self.c_puct))
                action = torch.where(active, action, 0)
                at_root = False
                state.set("action", action)
                state.set("done", (~active)[:, None])
                nxt = self.model.step(state)
                mask = nxt.get("action_mask")
                ends = ~mask.any(-1)
                child = tree.children_index[rows, node, action].long()
                new = (active & (child < 0)).nonzero().squeeze(-1)
                if new.numel():
                    expand(tree, rows[new], node[new], action[new], s + 1, nxt.get("reward")[new, 0])
                    leaf[new] = s + 1
                    is_new[new] = True
                    terminal[new] = ends[new]
                old = active & (child >= 0)
                node = torch.where(old, child, node)
                stop = old & ends
                leaf = torch.where(stop, child, leaf)
                terminal |= stop
                active = old & ~ends
                state = nxt
            state.set("done", terminal[:, None].clone())
            final = state.get("packed_volume").double()
            score = (final - base_volume) / V
            grow = (is_new & ~terminal).nonzero().squeeze(-1)
            if grow.numel():
                leaves = state[grow]
                tree.children_prior[rows[grow], s + 1] = self._prior(leaves, None)
                score[grow] = self._evaluate(leaves, base_volume[grow])
            backward(tree, rows, leaf, score)
        return paired_volume

    def _evaluate(self, leaves: TensorDictBase, base_volume: Tensor) -> Tensor:
        """Scores of live leaf states ``[L]`` against ``base_volume``: rollouts (averaged),
        the value network, or both mixed."""
        V = float(np.prod(self.bin_size))
        if self.leaf_eval == "value":
            return value_scores(self.value_net, leaves, self.value_key, self.network_dtype)
        if self.leaf_eval == "utilization":
            estimate = value_scores(self.value_net, leaves, self.value_key, self.network_dtype)
            return estimate - base_volume / V
        k = self.rollouts_per_leaf
        copies = leaves if k == 1 else leaves[
            torch.arange(leaves.shape[0], device=leaves.device).repeat_interleave(k)]
        final = rollout(self.model, copies, self.rollout_policy).double().reshape(-1, k).mean(-1)
        if self.leaf_eval == "mixed":
            estimate = value_scores(self.value_net, leaves, self.value_key, self.network_dtype) * V
            final = (1.0 - self.leaf_mix) * estimate + self.leaf_mix * final
        return (final - base_volume) / V

    # ---------------------------------------------------------------- numba path
    def _kernel_args(self, root, visible, hidden_from, draws):
        perms = np.ascontiguousarray(np.array(core.ORIENTATIONS[self.rotations], dtype=np.int64))
        return dict(
            hm0=root.get("height_map").long().contiguous().numpy(),
            buf0=root.get("buffer").long().contiguous().numpy(),
            cursor0=root.get("cursor").long().contiguous().numpy(),
            volume0=root.get("packed_volume").long().contiguous().numpy(),
            visible=visible.long().contiguous().numpy(),
            hidden_from=hidden_from.long().contiguous().numpy(),
            draws=draws.contiguous().numpy(),
            types=self.item_model.types.contiguous().numpy(),
            perms=perms,
            H=int(self.bin_size[2]),
            rule=kernels.RULE_IDS[rule_name(self.rules)],
            heuristic=kernels.HEURISTIC_IDS[self.rollout_name],
        )

    def _baseline_numba(self, root, visible, hidden_from, draws) -> tuple[Tensor, Tensor]:
        a = self._kernel_args(root, visible, hidden_from, draws)
        R = root.shape[0]
        volume = np.zeros(R, dtype=np.int64)
        first = np.zeros(R, dtype=np.int64)
        kernels.rollout_kernel(a["hm0"], a["buf0"], a["cursor0"], a["volume0"], a["visible"],
                               a["hidden_from"], a["draws"], 0, a["types"], a["perms"], a["H"],
                               a["rule"], a["heuristic"], volume, first)
        return torch.from_numpy(volume).double(), torch.from_numpy(first)

    def _search_numba(self, tree: Tree, root, visible, hidden_from, draws, base_volume,
                      root_first: Tensor | None) -> Tensor:
        a = self._kernel_args(root, visible, hidden_from, draws)
        mask0 = root.get("action_mask").contiguous().numpy()
        R = root.shape[0]
        paired_volume = np.zeros(R, dtype=np.float64)
        first = root_first if root_first is not None else torch.zeros(R, dtype=torch.long)
        kernels.search_kernel(a["hm0"], a["buf0"], a["cursor0"], a["volume0"], mask0, a["visible"],
                              a["hidden_from"], a["draws"], a["types"], a["perms"], a["H"], a["rule"],
                              a["heuristic"], base_volume.double().contiguous().numpy(),
                              float(np.prod(self.bin_size)), self.c_puct, self.heuristic_prior,
                              self.oracle, root_first is not None, first.long().contiguous().numpy(),
                              paired_volume, *(t.numpy() for t in tree))
        return torch.from_numpy(paired_volume)

    def extra_repr(self) -> str:
        mix = f", leaf_mix={self.leaf_mix:g}" if self.leaf_eval == "mixed" else ""
        worlds = f", worlds={self.worlds}" if self.worlds else ""
        guard = (f", switch_margin={self.switch_margin:g}, switch_cap={self.switch_cap:g}"
                 if self.switch_margin or self.switch_cap < math.inf else "")
        return (f"simulations={self.simulations}{worlds}, oracle={self.oracle}, backend={self.backend!r}, "
                f"rollout={self.rollout_name or type(self.rollout_policy).__name__}, "
                f"leaf_eval={self.leaf_eval!r}{mix}, c_puct={self.c_puct}, root={self.root_selection!r}{guard}")
