"""Networks: planes, shapes, action layout, masking, value range, TorchRL wrappers, checkpoints."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from rlpack.envs import PackingEnv, core
from rlpack.models import (CheckpointError, EnvShape, NetConfig, NetworkPolicy, PackingNet,
                           from_env, load_checkpoint, load_network, make_actor_critic,
                           make_policy_value, masked_distribution, masked_logits, network_payload,
                           NoValueError, ValueHeadBoundError, observation_planes, parameter_count,
                           observation_keys, save_checkpoint)
from rlpack.policies import make_policy

CASES = [  # (W, L, b, k, n)
    (4, 4, 1, 0, 0),
    (6, 5, 2, 1, 0),
    (5, 7, 3, 5, 2),
    (10, 10, 1, 1, 1),
]


def _env(W, L, b, k, n, batch=3, H=6):
    return PackingEnv(batch_size=batch, bin_size=(W, L, H), buffer_size=b, rotations=k,
                      lookahead=n, size_range=(1, 3), seed=0)


def _obs(td, net):
    keys = ["height_map", "buffer"] + (["lookahead"] if net.shape.lookahead else [])
    return [td[k] for k in keys]


def test_planes_content():
    hm = torch.tensor([[[0, 3], [6, 1]]])
    buf = torch.tensor([[[1, 2, 3], [0, 0, 0]]])
    look = torch.tensor([[[2, 2, 1]]])
    x = observation_planes(hm, buf, look, height=6)
    assert x.shape == (1, 1 + 3 * 3, 2, 2)
    assert torch.equal(x[0, 0], hm[0] / 6)
    assert torch.allclose(x[0, 1:4], torch.tensor([1, 2, 3.0])[:, None, None].expand(3, 2, 2) / 6)
    assert x[0, 4:7].abs().sum() == 0  # empty slot -> zero planes
    assert torch.allclose(x[0, 7:], torch.tensor([2, 2, 1.0])[:, None, None].expand(3, 2, 2) / 6)
    with pytest.raises(ValueError, match="buffer"):
        observation_planes(hm, buf[0], height=6)


@pytest.mark.parametrize("W,L,b,k,n", CASES)
def test_output_shapes(W, L, b, k, n):
    env = _env(W, L, b, k, n)
    net = from_env(env, "tiny")
    A = b * (k + 1) * W * L
    assert net.shape == EnvShape((W, L, 6), b, k, n) and net.shape.num_actions == A
    assert net.policy_trunk[0].in_channels == 1 + 3 * (b + n)
    td = env.reset()
    logits, value = net(*_obs(td, net))
    assert logits.shape == (3, A) and value.shape == (3, 1)
    assert torch.allclose(logits, net.policy_logits(*_obs(td, net)))
    assert torch.allclose(value, net.state_value(*_obs(td, net)))
    one, v1 = net(*_obs(td[1], net))  # unbatched
    assert one.shape == (A,) and v1.shape == (1,)
    assert torch.allclose(one, logits[1], atol=1e-6)
    stacked = torch.stack([td, td])  # two batch dims
    l2, v2 = net(*_obs(stacked, net))
    assert l2.shape == (2, 3, A) and v2.shape == (2, 3, 1)
    policy, critic = make_policy_value(net)
    out = critic(policy(td.clone()))
    assert out["logits"].shape == (3, A) and out["state_value"].shape == (3, 1)


def test_logit_layout_is_env_action_layout():
    """logit[a] is channel slot*(k+1)+o at cell (x, y), a = encode_action(slot, o, x, y)."""
    W, L, H, b, k = 3, 4, 12, 2, 1
    net = PackingNet(EnvShape((W, L, H), b, k), NetConfig(width=4, depth=1))

    class FirstPlane(nn.Module):
        def forward(self, x):  # the height-map plane, repeated over the trunk width
            return x[:, :1].expand(-1, 4, -1, -1)

    net.policy_trunk = FirstPlane()
    with torch.no_grad():
        net.policy_head.weight.fill_(0.25)  # sum of 4 equal planes -> the height-map plane
        net.policy_head.bias.copy_(torch.arange(b * (k + 1), dtype=torch.float32) * 100)
    hm = torch.arange(W * L).reshape(1, W, L)
    logits = net.policy_logits(hm, torch.ones(1, b, 3, dtype=torch.long))[0]
    slot, o, x, y = torch.meshgrid(torch.arange(b), torch.arange(k + 1), torch.arange(W),
                                   torch.arange(L), indexing="ij")
    a = core.encode_action(slot.flatten(), o.flatten(), x.flatten(), y.flatten(),
                           bin_size=(W, L, H), rotations=k)
    expected = (slot * (k + 1) + o).flatten() * 100 + hm[0][x.flatten(), y.flatten()] / H
    assert torch.allclose(logits[a], expected.float())


def test_masked_actions_have_zero_probability():
    env = _env(5, 5, 2, 1, 0, batch=4, H=5)
    td = env.reset()
    for _ in range(3):  # a few steps so the masks are non-trivial
        td = env.step(env.rand_action(td))["next"]
    net = from_env(env, "tiny")
    mask = td["action_mask"]
    assert (~mask).any()
    logits = net.policy_logits(td["height_map"], td["buffer"])
    p = masked_logits(logits, mask).softmax(-1)
    assert torch.all(p[~mask] == 0) and torch.allclose(p.sum(-1), torch.ones(4))
    d = masked_distribution(logits, mask)
    assert torch.all(d.probs[~mask] == 0)
    actor, critic = make_actor_critic(net)
    for _ in range(5):
        out = actor(td.clone())
        assert mask.gather(1, out["action"][:, None]).all()
        assert torch.isfinite(out["action_log_prob"]).all()
    for mode in ("greedy", "sample"):
        out = NetworkPolicy(net, mode=mode, seed=1)(td.clone())
        assert mask.gather(1, out["action"][:, None]).all()
    # a row with no feasible action stays finite and gets action 0
    dead = td.clone()
    dead["action_mask"][0] = False
    assert torch.isfinite(masked_distribution(logits, dead["action_mask"]).probs).all()
    assert int(NetworkPolicy(net)(dead)["action"][0]) == 0


def test_greedy_is_argmax_and_sampling_reproducible():
    env = _env(4, 4, 2, 1, 0, batch=5, H=4)
    td = env.reset()
    net = from_env(env, "tiny")
    greedy = NetworkPolicy(net)(td.clone())["action"]
    logits = masked_logits(net.policy_logits(td["height_map"], td["buffer"]), td["action_mask"])
    assert torch.equal(greedy, logits.argmax(-1))
    a = NetworkPolicy(net, "sample", seed=3)(td.clone())["action"]
    b = NetworkPolicy(net, "sample", seed=3)(td.clone())["action"]
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="mode"):
        NetworkPolicy(net, mode="best")


def test_value_range():
    env = _env(4, 4, 1, 0, 0, H=4)
    td = env.reset()
    for value_tanh, bounded in ((True, True), (False, False)):
        net = from_env(env, NetConfig.preset("tiny", value_tanh=value_tanh))
        with torch.no_grad():
            net.value_head.weight.fill_(50.0)
            net.value_head.bias.fill_(3.0)
        v = net.state_value(td["height_map"] + 3, td["buffer"])
        assert bool((v.abs() <= 1).all()) == bounded


def test_shared_trunk_and_parameter_groups():
    shape = EnvShape((5, 5, 5), 2, 1)
    separate = PackingNet(shape, "tiny")
    shared = PackingNet(shape, NetConfig.preset("tiny", shared_trunk=True))
    trunk = parameter_count(separate.policy_trunk)
    assert parameter_count(separate) - parameter_count(shared) == trunk
    assert {id(p) for p in shared.policy_parameters()} & {id(p) for p in shared.value_parameters()}
    assert not ({id(p) for p in separate.policy_parameters()}
                & {id(p) for p in separate.value_parameters()})
    n_sep = sum(p.numel() for p in separate.policy_parameters()) + sum(
        p.numel() for p in separate.value_parameters())
    assert n_sep == parameter_count(separate)


def test_paper_parameter_count():
    """Paper net (6 x 128, two networks) on a 10x10x10 bin, b=1, k=0: 1,498,242 parameters."""
    net = PackingNet(EnvShape((10, 10, 10)), "paper")
    trunk = (4 * 9 * 128 + 128) + 5 * (128 * 9 * 128 + 128)
    expected = 2 * trunk + (128 + 1) + (128 * 100 + 1)
    assert parameter_count(net) == expected == 1_498_242


def test_bad_inputs():
    net = PackingNet(EnvShape((4, 4, 4), 2, 0, lookahead=1), "tiny")
    hm, buf, look = torch.zeros(4, 4, dtype=torch.long), torch.ones(2, 3), torch.ones(1, 3)
    with pytest.raises(ValueError, match="height_map"):
        net.policy_logits(torch.zeros(4, 5), buf, look)
    with pytest.raises(ValueError, match="buffer"):
        net.policy_logits(hm, torch.ones(3, 3), look)
    with pytest.raises(ValueError, match="lookahead"):
        net.policy_logits(hm, buf)
    with pytest.raises(ValueError, match="preset"):
        NetConfig.preset("huge")
    with pytest.raises(ValueError, match="width"):
        NetConfig(width=0)
    with pytest.raises(ValueError, match="rotations"):
        EnvShape((4, 4, 4), rotations=2)
    with pytest.raises(TypeError, match="PackingEnv"):
        EnvShape.from_env(object())


def test_actor_critic_with_ppo_loss():
    """The factories plug into ClipPPOLoss + GAE: a rollout, a loss, finite gradients."""
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    env = _env(4, 4, 2, 1, 0, batch=2, H=4)
    net = from_env(env, NetConfig.preset("tiny", shared_trunk=True, value_tanh=False))
    actor, critic = make_actor_critic(net)
    with torch.no_grad():  # as in a collector
        data = env.rollout(4, actor, auto_reset=True)
        GAE(gamma=1.0, lmbda=0.95, value_network=critic)(data)
    loss = ClipPPOLoss(actor, critic)
    out = loss(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_checkpoint_round_trip(tmp_path):
    env = _env(5, 4, 2, 1, 1, H=5)
    net = from_env(env, NetConfig.preset("tiny", shared_trunk=True))
    td = env.reset()
    path = save_checkpoint(tmp_path / "sub" / "net.pt", net, step=7, note="x")
    assert not list(path.parent.glob(".*tmp"))  # no temporary file left behind
    loaded = load_network(path)
    assert loaded.config == net.config and loaded.shape == net.shape and not loaded.training
    net.set_precision(None)  # the loaded net's layout (channels-last on a CPU): bitwise equal
    for a, b in zip(net(*_obs(td, net)), loaded(*_obs(td, loaded))):
        assert torch.equal(a, b)
    data = load_checkpoint(path)
    assert data["step"] == 7 and data["note"] == "x"
    policy = NetworkPolicy.from_checkpoint(path)
    assert torch.equal(policy(td.clone())["action"], NetworkPolicy(net)(td.clone())["action"])
    save_checkpoint(path, net, step=8)  # overwrite in place
    assert load_checkpoint(path)["step"] == 8
    with pytest.raises(ValueError, match="reserved|may not"):
        save_checkpoint(path, net, network=1)


def test_checkpoint_errors(tmp_path):
    net = PackingNet(EnvShape((4, 4, 4)), "tiny")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_network(tmp_path / "missing.pt")
    good = save_checkpoint(tmp_path / "good.pt", net)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    for path in (truncated, garbage):
        with pytest.raises(CheckpointError, match="corrupt or truncated"):
            load_network(path)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not an rlpack checkpoint"):
        load_network(foreign)
    data = load_checkpoint(good)
    data["network"]["net_config"]["width"] = 16  # weights no longer fit the config
    torch.save(data, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="mismatch.pt"):
        load_network(tmp_path / "mismatch.pt")


def test_float64_and_device_of_parameters():
    net = PackingNet(EnvShape((4, 4, 4)), "tiny").double()
    logits, value = net(torch.zeros(2, 4, 4, dtype=torch.long), torch.ones(2, 1, 3))
    assert logits.dtype == value.dtype == torch.float64


# ------------------------------------------------------------ any bin size (issue 18)
SIZES = [(10, 10, 10), (20, 20, 20), (13, 27, 17)]


def _feasible_steps(net, bin_size, b=1, k=0, steps=4):
    """Greedy actions of ``net`` in an env of ``bin_size`` are feasible for a few steps."""
    env = PackingEnv(batch_size=3, bin_size=bin_size, buffer_size=b, rotations=k, generator="cut2")
    policy = NetworkPolicy(net)
    td = env.reset()
    for _ in range(steps):
        td = policy(td)
        live = ~td["done"].reshape(-1)
        assert td["action_mask"].gather(1, td["action"][:, None])[live].all()
        td = env.step(td)["next"]


def test_pooled_value_head_runs_and_acts_on_three_sizes():
    net = PackingNet(EnvShape((8, 8, 8), buffer_size=2, rotations=1),
                     NetConfig.preset("tiny", value_head="pooled"))
    for size in SIZES:
        moved = net.at_bin_size(size)
        W, L, _ = size
        logits, value = moved(torch.zeros(2, W, L, dtype=torch.long), torch.ones(2, 2, 3))
        assert logits.shape == (2, 2 * 2 * W * L) and value.shape == (2, 1)
        assert not any("value_head.weight" in k and v.shape[-1] != 8
                       for k, v in moved.state_dict().items())
        _feasible_steps(moved, size, b=2, k=1)


def test_moving_keeps_the_weights_and_the_precision():
    net = PackingNet(EnvShape((6, 6, 6)), NetConfig.preset("tiny", value_head="pooled"))
    same = net.at_bin_size((6, 6, 6))
    hm, buf = torch.randint(0, 6, (3, 6, 6)), torch.randint(1, 4, (3, 1, 3))
    for a, b in zip(net(hm, buf), same(hm, buf)):
        assert torch.equal(a, b)
    assert net.set_precision(torch.bfloat16).at_bin_size((9, 9, 9)).compute_dtype == torch.bfloat16


def test_default_value_head_is_the_linear_one_and_committed_networks_load():
    assert NetConfig().value_head == "linear"
    with pytest.raises(ValueError, match="value_head"):
        NetConfig(value_head="mean")
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results"
    for path in sorted(root.rglob("*.pt")):
        net = load_network(path)  # unchanged: no value_head entry means "linear"
        assert net.config.value_head == "linear"
        if net.value_missing == "policy-only":
            continue
        W, L, _ = net.shape.bin_size
        assert net.value_head.in_features == net.config.width * W * L


def test_a_10x10_network_acts_at_other_sizes_with_its_policy_only(tmp_path):
    net = PackingNet(EnvShape((10, 10, 10)), "tiny")  # linear value head, as the committed nets
    path = save_checkpoint(tmp_path / "net.pt", net)
    for size in SIZES:
        moved = load_network(path, bin_size=size)
        _feasible_steps(moved, size)
        W, L, _ = size
        if size == (10, 10, 10):
            assert moved.state_value(torch.zeros(W, L), torch.ones(1, 3)).shape == (1,)
            continue
        with pytest.raises(ValueHeadBoundError, match="10x10 cells it was trained on"):
            moved.state_value(torch.zeros(W, L), torch.ones(1, 3))
        with pytest.raises(CheckpointError, match="policy only"):
            save_checkpoint(tmp_path / "moved.pt", moved)
    env = PackingEnv(batch_size=2, bin_size=(20, 20, 20), generator="rs")
    policy = make_policy("network", env, checkpoint=str(path))  # the registry moves it
    assert policy.net.shape.bin_size == (20, 20, 20)


@pytest.mark.parametrize("shared", [False, True])
def test_a_policy_only_bfloat16_file_acts_as_its_network_and_refuses_a_value(tmp_path, shared):
    torch.manual_seed(0)
    net = PackingNet(EnvShape((10, 10, 10), buffer_size=2, rotations=1),
                     NetConfig.preset("tiny", shared_trunk=shared, mask_planes=True))
    full = save_checkpoint(tmp_path / "full.pt", net)
    small = tmp_path / "small.pt"
    torch.save({**load_checkpoint(full), "network": network_payload(net.policy_only(), torch.bfloat16)},
               small)
    assert small.stat().st_size < 0.6 * full.stat().st_size  # half the bytes, less the value
    loaded = load_network(small)
    assert loaded.value_missing == "policy-only" and loaded.value_head is None
    assert loaded.value_trunk is None and not list(loaded.value_parameters())
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    for k, v in loaded.state_dict().items():  # the policy's weights, rounded to bfloat16
        assert torch.equal(v, net.state_dict()[k].to(torch.bfloat16).float())
    env = PackingEnv(batch_size=3, bin_size=(10, 10, 10), buffer_size=2, rotations=1)
    td = env.reset()
    args = td["height_map"], td["buffer"], td["action_mask"]
    assert torch.allclose(loaded.policy_logits(*args), net.policy_logits(*args), atol=0.05)
    with pytest.raises(NoValueError, match="policy only"):
        loaded.state_value(*args)
    with pytest.raises(NoValueError, match="policy only"):
        loaded(*args)
    assert load_network(small, bin_size=(6, 6, 6)).value_missing == "policy-only"  # moves too
    again = save_checkpoint(tmp_path / "again.pt", loaded)  # saves policy only, no error
    assert load_network(again).value_missing == "policy-only"
    _feasible_steps(loaded, (10, 10, 10), b=2, k=1)


def test_mask_planes_read_the_action_mask_by_name_or_position():
    env = _env(5, 5, 2, 1, 0, batch=3)
    td = env.reset()
    net = PackingNet(EnvShape.from_env(env), NetConfig.preset("tiny", mask_planes=True))
    assert observation_keys(net) == ["height_map", "buffer", "action_mask"]
    assert net.policy_trunk[0].in_channels == EnvShape.from_env(env).in_channels + 4
    hm, buf, mask = td["height_map"], td["buffer"], td["action_mask"]
    by_name = net.policy_logits(hm, buf, action_mask=mask)
    assert torch.equal(by_name, net.policy_logits(hm, buf, mask))
    assert not torch.equal(by_name, net.policy_logits(hm, buf, action_mask=~mask))  # it reads it
    with pytest.raises(ValueError, match="action_mask"):
        net.policy_logits(hm, buf)
    # a lookahead net takes the lookahead first, then the mask
    env = _env(5, 5, 1, 0, 2)
    td = env.reset()
    net = PackingNet(EnvShape.from_env(env), NetConfig.preset("tiny", mask_planes=True))
    assert observation_keys(net) == ["height_map", "buffer", "lookahead", "action_mask"]
    obs = [td[k] for k in observation_keys(net)]
    assert torch.equal(net.policy_logits(*obs), net.policy_logits(
        td["height_map"], td["buffer"], lookahead=td["lookahead"], action_mask=td["action_mask"]))
    assert NetworkPolicy(net).in_keys == observation_keys(net)


def test_score_planes_are_the_best_ranking_and_a_widened_network_acts_as_before(tmp_path):
    from rlpack.heuristics import BestScore

    env = _env(5, 5, 2, 1, 0, batch=4)
    td = env.reset()
    for _ in range(2):  # a few items in, so the ranking is not the empty bin's
        td = env.step(BestScore.from_env(env)(td))["next"]
    net = PackingNet(EnvShape.from_env(env), NetConfig.preset("tiny", mask_planes=True))
    wide = net.with_score_planes("best")
    shape = EnvShape.from_env(env)
    assert observation_keys(wide) == ["height_map", "buffer", "action_mask"]
    assert wide.policy_trunk[0].in_channels == shape.in_channels + 2 * shape.action_channels
    assert not wide.policy_trunk[0].weight[:, -shape.action_channels:].any()  # start at zero
    obs = [td[k] for k in observation_keys(wide)]
    assert torch.equal(wide.policy_logits(*obs), net.policy_logits(*obs))
    assert torch.equal(wide.state_value(*obs), net.state_value(*obs))
    # the last b*(k+1) planes are best's ranking of every action
    planes, _ = wide.planes(*obs)
    expected = BestScore(env.bin_size, env.rotations, rules=env.rules).preference(td)
    assert torch.equal(planes[:, -shape.action_channels:].flatten(1), expected)
    with torch.no_grad():  # and the network reads them
        wide.policy_trunk[0].weight[:, -shape.action_channels:] = 1.0
    assert not torch.equal(wide.policy_logits(*obs), net.policy_logits(*obs))
    # the file keeps them; the moved and policy-only networks too
    loaded = load_network(save_checkpoint(tmp_path / "wide.pt", wide))
    assert loaded.config.score_planes == "best"
    assert torch.allclose(loaded.policy_logits(*obs), wide.policy_logits(*obs), atol=1e-5)
    assert torch.equal(wide.policy_only().policy_logits(*obs), wide.policy_logits(*obs))
    assert wide.at_bin_size((6, 6, 6)).scorer.bin_size == (6, 6, 6)
    _feasible_steps(loaded, (5, 5, 6), b=2, k=1)
    with pytest.raises(ValueError, match="already reads score planes"):
        wide.with_score_planes()
    with pytest.raises(ValueError, match="score_planes"):
        NetConfig(score_planes="worst")
    with pytest.raises(ValueError, match="bogus"):
        NetConfig(score_planes="best", score_rules="bogus")


def test_a_widened_network_computes_the_same_and_its_new_planes_train(tmp_path):
    env = _env(5, 5, 2, 1, 0, batch=4)
    td = env.reset()
    for value_head in ("linear", "pooled"):
        net = PackingNet(EnvShape.from_env(env), NetConfig.preset(
            "tiny", mask_planes=True, score_planes="best", score_prior=2.0, value_head=value_head))
        wide = net.widened(3 * net.config.width)
        assert wide.config == dataclasses.replace(net.config, width=3 * net.config.width)
        obs = [td[k] for k in observation_keys(wide)]
        assert torch.allclose(wide.policy_logits(*obs), net.policy_logits(*obs), atol=1e-5)
        assert torch.allclose(wide.state_value(*obs), net.state_value(*obs), atol=1e-6)
        old = net.config.width
        for layer in list(wide.policy_trunk)[2::2]:  # the old planes read no new one
            assert not layer.weight[:old, old:].any() and layer.weight[old:].any()
        assert not wide.policy_head.weight[:, old:].any()
        # one step of a policy loss moves the new planes' zero outgoing weights
        opt = torch.optim.SGD(wide.policy_parameters(), lr=0.1)
        wide.policy_logits(*obs).logsumexp(-1).sum().backward()
        opt.step()
        assert wide.policy_head.weight[:, old:].any()
    # the policy-only network widens to a policy-only one; the file loads and acts
    small = net.policy_only().widened(2 * net.config.width)
    assert small.value_head is None and small.value_missing == "policy-only"
    loaded = load_network(save_checkpoint(tmp_path / "wide.pt", small))
    assert torch.allclose(loaded.policy_logits(*obs), net.policy_logits(*obs), atol=1e-5)
    assert torch.equal(net.widened(net.config.width).policy_head.weight, net.policy_head.weight)
    with pytest.raises(ValueError, match="narrower"):
        net.widened(net.config.width - 1)


def test_a_score_prior_adds_the_ranking_to_the_logits_and_a_large_one_acts_as_best():
    from rlpack.heuristics import BestScore

    env = _env(5, 5, 2, 1, 0, batch=4)
    td = env.reset()
    for _ in range(2):
        td = env.step(BestScore.from_env(env)(td))["next"]
    net = PackingNet(EnvShape.from_env(env), NetConfig.preset("tiny", mask_planes=True))
    ranking = BestScore(env.bin_size, env.rotations, rules=env.rules).preference(td)
    blend = net.with_score_planes("best", prior=4.0)
    obs = [td[k] for k in observation_keys(blend)]
    assert blend.config.score_prior == 4.0
    assert torch.allclose(blend.policy_logits(*obs), net.policy_logits(*obs) + 4.0 * ranking, atol=1e-5)
    logits, _ = blend(*obs)  # forward adds it too
    assert torch.allclose(logits, blend.policy_logits(*obs))
    greedy = masked_logits(net.with_score_planes("best", prior=1e4).policy_logits(*obs),
                           td["action_mask"]).argmax(-1)
    assert torch.equal(greedy, BestScore.from_env(env)(td.clone())["action"])
    with pytest.raises(ValueError, match="score_prior"):
        NetConfig(score_prior=1.0)
