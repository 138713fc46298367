"""Device placement and host read-backs on the hot path (issue 16).

Tests taking the ``device`` fixture run on ``pytest --device cuda`` too (default cpu):
the env's torch backend, the networks, the planner, the replay buffer and the loss keep
their tensors on that device, and a tiny AlphaBPP run trains there. The read-back
counts run on the CPU (``torch.Tensor`` methods wrapped): a read-back is what blocks
the host on a GPU (``.item()``, ``bool(t)``, ``int(t)``, ``.tolist()``, ``.cpu()``,
``.numpy()``, ``nonzero``, masked indexing).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import sys

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from rlpack.algorithms.alphabpp import AlphaBPP, AlphaBPPConfig, NetworkModule
from rlpack.envs import PackingEnv, core
from rlpack.models import NetworkPolicy, from_env
from rlpack.objectives import AlphaBPPLoss
from rlpack.planners import MCTS
from rlpack.transforms import SymmetryExpand

TINY_NET = dict(bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1")


def on(device: torch.device, td: TensorDictBase) -> list[str]:
    """The keys of ``td`` whose tensors are not on ``device`` (empty when all are)."""
    return [str(k) for k, v in td.items(include_nested=True, leaves_only=True)
            if v.device.type != device.type]


# ------------------------------------------------------------------ on the device
def test_env_torch_backend_keeps_the_state_on_the_device(device):
    env = PackingEnv(batch_size=8, buffer_size=3, rotations=1, generator="rs", backend="torch",
                     device=device)
    reference = PackingEnv(batch_size=8, buffer_size=3, rotations=1, generator="rs")
    td, ref = env.reset(), reference.reset()
    for _ in range(5):
        assert on(device, td) == []
        assert torch.equal(td["action_mask"].cpu(), ref["action_mask"])  # numba on the CPU
        td["action"] = td["action_mask"].long().argmax(-1)
        ref["action"] = td["action"].cpu()
        td, ref = env.step(td)["next"], reference.step(ref)["next"]
    assert torch.equal(td["height_map"].cpu(), ref["height_map"])


def test_network_policy_and_modules_stay_on_the_device(device):
    env = PackingEnv(batch_size=4, device=device, **TINY_NET)
    net = from_env(env, "tiny")
    td = env.reset()
    out = NetworkPolicy(net)(td.clone())
    assert out["action"].device.type == device.type
    logits = NetworkModule(net, "policy")(td.clone())["logits"]
    value = NetworkModule(net, "value")(td.clone())["state_value"]
    assert logits.device.type == value.device.type == device.type


@pytest.mark.parametrize("oracle", [True, False])
def test_planner_searches_on_the_device(device, oracle):
    env = PackingEnv(batch_size=3, device=device, **TINY_NET)
    prior = NetworkModule(from_env(env, "tiny"), "policy")
    planner = MCTS(env, simulations=6, rollout_policy="prior", prior_net=prior, oracle=oracle)
    assert planner.device.type == device.type and planner.backend == "torch"
    td = env.reset()
    out = planner(td.clone())
    assert on(device, out) == []
    assert planner._workspace.node_visits.device.type == device.type  # the tree too
    assert bool(td["action_mask"].gather(1, out["action"][:, None]).all())
    assert torch.allclose(out["mcts_policy"].sum(-1), torch.ones(3, device=device))


def test_replay_sampling_and_loss_stay_on_the_device(device):
    env = PackingEnv(batch_size=16, device=device, **TINY_NET)
    net = from_env(env, "tiny")
    td = env.reset()
    pi = td["action_mask"].float() / td["action_mask"].sum(-1, keepdim=True)
    data = TensorDict({"height_map": td["height_map"].to(torch.int16), "buffer": td["buffer"],
                       "action_mask": td["action_mask"], "mcts_policy": pi,
                       "z": torch.zeros(16, device=device)}, batch_size=[16], device=device)
    replay = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, priority_key="td_error",
                                               storage=LazyTensorStorage(256, device=device),
                                               batch_size=32)
    replay.append_transform(SymmetryExpand((4, 4, 4), 0))
    replay.extend(data)
    batch = replay.sample()
    assert on(device, batch.exclude("index")) == []
    losses = AlphaBPPLoss.from_network(net)(batch)
    assert on(device, losses) == []
    (losses["loss_value"] + losses["loss_policy"] + losses["loss_l2"]).backward()
    assert all(p.grad.device.type == device.type for p in net.parameters() if p.grad is not None)
    replay.update_tensordict_priority(batch)


def test_tiny_alphabpp_trains_on_the_device(device):
    cfg = AlphaBPPConfig(bin_size=(4, 4, 4), size_range=(1, 2), data="cut1", eval_data="cut1",
                         num_envs=4, net_width=8, net_depth=2, simulations=4,
                         steps_per_iteration=2, batch_size=16, min_replay=16,
                         updates_per_iteration=2, replay_size=1024, eval_num=4, eval_every=0,
                         wandb="disabled", progress=False, precision="float32",
                         device=str(device))
    algo = AlphaBPP(cfg)
    try:
        metrics, i = {}, 0
        while algo.updates == 0 and i < 60:  # until episodes have ended and the replay fills
            metrics = algo.iteration(i)
            i += 1
        assert algo.updates > 0 and torch.isfinite(torch.tensor(metrics["loss"]))
        assert next(algo.net.parameters()).device.type == device.type
        assert algo.replay.sample().get("height_map").device.type == device.type
    finally:
        algo.close()


# ------------------------------------------------------------------ read-backs (CPU)
@contextlib.contextmanager
def count_read_backs():
    """Count the host read-backs made inside the block, by ``(kind, "file:function")``."""
    calls: collections.Counter = collections.Counter()
    T = torch.Tensor
    names = ("item", "tolist", "cpu", "numpy", "nonzero", "__bool__", "__int__", "__float__",
             "__index__")
    saved = {name: getattr(T, name) for name in names + ("__getitem__", "__setitem__")}

    def site() -> str:
        frame = sys._getframe(2)
        return f"{frame.f_code.co_filename.split('/')[-1]}:{frame.f_code.co_name}"

    def counted(name):
        def wrapper(self, *args, **kwargs):
            calls[(name, site())] += 1
            return saved[name](self, *args, **kwargs)
        return wrapper

    def is_mask(index) -> bool:
        items = index if isinstance(index, tuple) else (index,)
        return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)

    def getitem(self, index):
        if is_mask(index):
            calls[("masked index", site())] += 1
        return saved["__getitem__"](self, index)

    def setitem(self, index, value):
        if is_mask(index):
            calls[("masked index", site())] += 1
        return saved["__setitem__"](self, index, value)

    try:
        for name in names:
            setattr(T, name, counted(name))
        T.__getitem__, T.__setitem__ = getitem, setitem
        yield calls
    finally:
        for name, method in saved.items():
            setattr(T, name, method)


@pytest.fixture
def gpu_mask_path(monkeypatch):
    """The torch mask backend as on a GPU: the bin-sized patch window (no read-back)."""
    monkeypatch.setattr(core, "_stats_torch", functools.partial(core._stats_torch, bin_window=True))


def test_bin_window_gives_the_same_stats():
    g = torch.Generator().manual_seed(0)
    height_map = torch.randint(0, 6, (40, 6, 5), generator=g)
    sizes = torch.randint(0, 8, (40, 6, 3), generator=g)  # some past a wall, some empty
    fitted = core._stats_torch(height_map, sizes, 6, bin_window=False)
    binned = core._stats_torch(height_map, sizes, 6, bin_window=True)
    for name in fitted._fields:
        assert torch.equal(getattr(fitted, name), getattr(binned, name)), name


@pytest.mark.parametrize("invalid_action", ["raise", "terminate"])
def test_env_step_reads_back_once(gpu_mask_path, invalid_action):
    env = PackingEnv(batch_size=8, buffer_size=3, rotations=1, generator="rs", backend="torch",
                     invalid_action=invalid_action)
    td = env.reset()
    for _ in range(3):
        td["action"] = td["action_mask"].long().argmax(-1)
        with count_read_backs() as calls:
            td = env.step(td)["next"]
        assert sum(calls.values()) <= 1, dict(calls)


def test_network_decision_reads_nothing_back(gpu_mask_path):
    env = PackingEnv(batch_size=8, **TINY_NET)
    policy = NetworkPolicy(from_env(env, "tiny"))
    td = env.reset()
    with count_read_backs() as calls:
        policy(td)
    assert sum(calls.values()) == 0, dict(calls)


def test_search_reads_back_only_loop_control(gpu_mask_path):
    """What remains in a search decision: per simulation, one read a tree level (any row
    still descending), the new node's rows, the finished rows of each rollout step, one
    read a backed-up level, and each model step's one; per decision, the live rows and
    the simulated streams' length. Each is a count or an index list, never the states;
    their number follows the depth of the tree and the length of the rollouts. The item
    model's own tables are CPU tensors (reading them is no device sync)."""
    env = PackingEnv(batch_size=4, backend="torch", **TINY_NET)  # the mask path of a GPU
    prior = NetworkModule(from_env(env, "tiny"), "policy")
    simulations = 5
    planner = MCTS(env, simulations=simulations, rollout_policy="prior", prior_net=prior,
                   oracle=False)
    td = env.reset()
    steps = []  # rows' model steps, counted at the model
    step = planner.model.step
    planner.model.step = lambda state: steps.append(1) or step(state)
    with count_read_backs() as calls:
        planner(td)
    cpu_tables = {"items.py:min_volume", "items.py:sample"}  # the item model's, on the CPU
    device_reads = {key: n for key, n in calls.items() if key[1] not in cpu_tables}
    kinds = collections.Counter(kind for kind, _ in device_reads)
    assert set(kinds) <= {"nonzero", "__bool__", "__int__", "tolist"}, dict(calls)
    assert sum(n for (kind, _), n in device_reads.items() if kind == "tolist") == len(steps)
    files = {where.split(":")[0] for _, where in calls}
    assert files <= {"packing.py", "mcts.py", "rollout.py", "tree.py", "items.py"}, dict(calls)
    # per decision: the live rows, the streams' length, the hidden items' count
    for key in (("nonzero", "mcts.py:forward"), ("__int__", "mcts.py:_streams"),
                ("__int__", "items.py:hidden_count")):
        assert device_reads.pop(key) == 1, key
    # bounded by the model steps (a level or a rollout step each) and the back-ups
    max_depth = 4 * 4 * 2  # the 4x4x4 bin holds at most 32 unit items
    assert sum(calls.values()) <= 3 * len(steps) + simulations * (max_depth + 2) + 4
