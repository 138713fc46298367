"""The networks' bfloat16 fast path: detection, fallback, and that it computes the same thing."""

import pytest
import torch

from rlpack.algorithms import common
from rlpack.algorithms.alphabpp import AlphaBPPConfig, make_network
from rlpack.algorithms.common import make_env
from rlpack.models import EnvShape, PackingNet, bf16_is_fast, precision, resolve_precision


def _inputs(n=6, size=(5, 4, 6), b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    hm = torch.randint(0, size[2], (n, size[0], size[1]), generator=g)
    buf = torch.randint(1, 4, (n, b, 3), generator=g)
    return hm, buf


def _net(seed=0):
    torch.manual_seed(seed)
    return PackingNet(EnvShape((5, 4, 6), buffer_size=2, rotations=1), "tiny")


def test_resolve_precision_names_and_errors():
    assert resolve_precision("float32") is None
    assert resolve_precision("bfloat16") is torch.bfloat16
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp8")


def test_auto_follows_the_cpu_flags(monkeypatch):
    monkeypatch.setattr(precision, "_cpu_flags", lambda: frozenset({"avx2", "fma"}))
    assert not bf16_is_fast("cpu") and resolve_precision("auto", "cpu") is None
    monkeypatch.setattr(precision, "_cpu_flags", lambda: frozenset({"avx2", "amx_bf16"}))
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: True)
    assert bf16_is_fast("cpu") and resolve_precision("auto", "cpu") is torch.bfloat16
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    assert resolve_precision("auto", "cpu") is None  # no oneDNN: the clean fallback


def test_bf16_outputs_are_float32_and_close_to_the_reference():
    ref, fast = _net(), _net().set_precision(torch.bfloat16)
    hm, buf = _inputs()
    (l32, v32), (l16, v16) = ref(hm, buf), fast(hm, buf)
    assert l16.dtype == v16.dtype == torch.float32 and l16.shape == l32.shape
    assert torch.allclose(l16, l32, atol=0.05, rtol=0.05)
    assert torch.allclose(v16, v32, atol=0.05)
    assert torch.allclose(fast.policy_logits(hm, buf), l16) and torch.allclose(fast.state_value(hm, buf), v16)
    assert all(p.is_contiguous(memory_format=torch.channels_last)
               for p in fast.policy_trunk.parameters() if p.dim() == 4)


def test_master_weights_stay_float32_and_the_weights_are_portable():
    fast = _net().set_precision(torch.bfloat16)
    hm, buf = _inputs()
    logits, value = fast(hm, buf)
    (logits.logsumexp(-1).sum() + value.sum()).backward()
    assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in fast.parameters())
    # a checkpoint of the fast net loads into a plain float32 net and computes exactly as it
    plain = _net(seed=1)
    plain.load_state_dict(fast.state_dict())
    back = fast.set_precision(None, channels_last=False)
    assert back.compute_dtype is None
    assert torch.equal(plain(hm, buf)[0], back(hm, buf)[0])


def test_float32_on_a_cpu_takes_the_channels_last_layout_and_computes_the_same():
    ref, cl = _net(), _net().set_precision(None)
    assert cl.channels_last and not ref.channels_last and cl.compute_dtype is None
    assert all(p.is_contiguous(memory_format=torch.channels_last)
               for p in cl.policy_trunk.parameters() if p.dim() == 4)
    hm, buf = _inputs()
    (l_ref, v_ref), (l_cl, v_cl) = ref(hm, buf), cl(hm, buf)
    assert torch.allclose(l_cl, l_ref, atol=1e-5) and torch.allclose(v_cl, v_ref, atol=1e-5)
    (l_cl.logsumexp(-1).sum() + v_cl.sum()).backward()
    (l_ref.logsumexp(-1).sum() + v_ref.sum()).backward()
    assert all(torch.allclose(a.grad, b.grad, atol=1e-5)
               for a, b in zip(cl.parameters(), ref.parameters()))
    assert not _net().set_precision(None, channels_last=False).channels_last


def test_float64_nets_keep_their_dtype():
    net = _net().double()
    assert net(*_inputs())[0].dtype == torch.float64


def test_alphabpp_config_sets_the_precision():
    base = dict(bin_size=(4, 4, 4), size_range=(1, 2), net_width=8, net_depth=2, eval_num=2)
    for name, want in (("float32", None), ("bfloat16", torch.bfloat16),
                       ("auto", resolve_precision("auto", "cpu"))):
        cfg = AlphaBPPConfig(**base, precision=name)
        assert make_network(make_env(cfg, num_envs=1), cfg).compute_dtype is want
    with pytest.raises(ValueError, match="precision"):
        AlphaBPPConfig(**base, precision="half")


def test_a_loaded_network_takes_the_fast_float32_layout(tmp_path):
    from rlpack.models import load_network, save_checkpoint
    net = _net()
    path = save_checkpoint(tmp_path / "net.pt", net)
    loaded = load_network(path)
    assert loaded.channels_last and loaded.compute_dtype is None
    hm, buf = _inputs()
    assert torch.allclose(loaded(hm, buf)[0], net(hm, buf)[0], atol=1e-5)


def test_model_free_networks_take_the_cpu_layout():
    cfg = common.ModelFreeConfig(bin_size=(4, 4, 4), size_range=(1, 2), net_width=8, net_depth=2)
    net = common.make_network(make_env(cfg), cfg)
    assert net.compute_dtype is None and net.channels_last
    assert all(p.is_contiguous(memory_format=torch.channels_last)
               for p in net.policy_trunk.parameters() if p.dim() == 4)


def test_cpu_bf16_flags_are_the_bf16_units_the_cpu_reports(monkeypatch):
    monkeypatch.setattr(precision, "_cpu_flags", lambda: frozenset({"avx2", "avx512_bf16", "sse"}))
    assert precision.cpu_bf16_flags() == {"avx512_bf16"}


def test_the_profile_splits_all_of_its_time_among_owners():
    import cProfile
    import pstats

    from rlpack.bench.profile import OWNERS, time_by_owner, top_functions

    net, (hm, buf) = _net(), _inputs()
    env = make_env(AlphaBPPConfig(bin_size=(4, 4, 4), buffer_size=1, rotations=0), num_envs=2)
    profiler = cProfile.Profile()
    profiler.enable()
    net(hm, buf)[0].sum().backward()
    env.rollout(3)
    profiler.disable()
    stats = pstats.Stats(profiler)
    owners = time_by_owner(stats)
    assert set(owners) <= {owner for owner, _ in OWNERS}
    assert sum(owners.values()) == pytest.approx(sum(v[2] for v in stats.stats.values()))
    for owner in ("network: convolutions", "network: backward pass (autograd engine)",
                  "environment: step and feasibility masks", "torchrl and tensordict bookkeeping"):
        assert owners.get(owner, 0) > 0, owner
    top = top_functions(stats, n=3)
    assert len(top) == 3 and top[0]["seconds"] >= top[-1]["seconds"]
