"""Networks combined: weight soups (rlpack.models.soup, recipes/soup_networks.py) and logit
ensembles (rlpack.models.EnsemblePolicy, the "ensemble" policy)."""

import pathlib
import sys

import pytest
import torch

from rlpack.envs import PackingEnv
from rlpack.evaluation import evaluate, load_dataset
from rlpack.models import (EnsemblePolicy, EnvShape, NetConfig, NetworkPolicy, PackingNet, load_network,
                           save_checkpoint)
from rlpack.models.masking import masked_logits
from rlpack.policies import make_policy
from rlpack.models.soup import average_networks

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "recipes"))
import soup_networks  # noqa: E402

SHAPE = EnvShape((4, 4, 4))


def _net(seed: int, **config) -> PackingNet:
    torch.manual_seed(seed)
    return PackingNet(SHAPE, NetConfig.preset("tiny", **config))


def test_soup_of_copies_is_the_network():
    net = _net(0)
    soup = average_networks([net, net, net])
    hm, buf = torch.randint(0, 4, (5, 4, 4)), torch.randint(1, 3, (5, 1, 3))
    assert torch.allclose(soup.policy_logits(hm, buf), net.policy_logits(hm, buf), atol=1e-6)
    assert torch.allclose(soup.state_value(hm, buf), net.state_value(hm, buf), atol=1e-6)


def test_soup_is_the_weighted_mean_of_every_weight():
    a, b = _net(1), _net(2)
    soup = average_networks([a, b], weights=[3, 1])
    for key, value in soup.state_dict().items():
        assert torch.allclose(value, 0.75 * a.state_dict()[key] + 0.25 * b.state_dict()[key]), key
    assert not soup.training


def test_a_policy_only_member_makes_the_soup_policy_only():
    a, b = _net(1), _net(2).policy_only()
    soup = average_networks([a, b])
    assert soup.value_head is None and soup.value_missing == "policy-only"
    key = "policy_head.weight"
    assert torch.allclose(soup.state_dict()[key], (a.state_dict()[key] + b.state_dict()[key]) / 2)


@pytest.mark.parametrize("other, message", [
    (lambda: PackingNet(EnvShape((4, 4, 4), buffer_size=2), "tiny"), "member 1 is for EnvShape"),
    (lambda: _net(3, mask_planes=True), "member 1 has config"),
])
def test_members_of_another_architecture_are_named(other, message):
    with pytest.raises(ValueError, match=message):
        average_networks([_net(0), other()])


@pytest.mark.parametrize("nets, weights, message", [
    (1, None, "at least two networks"),
    (2, [1.0], "2 networks"),
    (2, [1.0, -1.0], "non-negative"),
    (2, [0.0, 0.0], "not all zero"),
])
def test_bad_member_counts_and_weights_are_named(nets, weights, message):
    with pytest.raises(ValueError, match=message):
        average_networks([_net(i) for i in range(nets)], weights)


def test_recipe_writes_a_soup_that_acts(tmp_path, capsys):
    paths = []
    for seed in (1, 2):
        paths.append(save_checkpoint(tmp_path / f"m{seed}.pt", _net(seed), config={"seed": seed}))
    out = tmp_path / "soup.pt"
    soup_networks.main([str(p) for p in paths] + ["--out", str(out)])
    assert "the soup of 2 networks" in capsys.readouterr().out
    soup = load_network(out)
    expected = average_networks([load_network(p) for p in paths])
    for key, value in soup.state_dict().items():
        assert torch.equal(value, expected.state_dict()[key]), key
    data = torch.load(out, weights_only=True)
    assert data["soup"] == {"members": [str(p) for p in paths], "weights": [1.0, 1.0]}
    assert data["config"] == {"seed": 1}
    env = PackingEnv(batch_size=3, bin_size=(4, 4, 4), size_range=(1, 2), seed=0)
    td = env.rollout(100, NetworkPolicy(soup), break_when_all_done=True)
    assert bool(td["next", "done"][:, -1].all())


def test_recipe_refuses_to_overwrite_a_member_and_names_a_missing_one(tmp_path):
    member = save_checkpoint(tmp_path / "m.pt", _net(0))
    with pytest.raises(SystemExit):
        soup_networks.main([str(member), str(member), "--out", str(member)])
    with pytest.raises(SystemExit):
        soup_networks.main([str(member), str(tmp_path / "missing.pt"), "--out", str(tmp_path / "s.pt")])
    assert not (tmp_path / "s.pt").exists()


def test_soup_module_examples_run():
    import doctest

    from rlpack.models import soup

    assert doctest.testmod(soup).failed == 0


def test_ensemble_plays_the_argmax_of_the_mean_log_policy():
    env = PackingEnv(batch_size=6, bin_size=(4, 4, 4), size_range=(1, 2), seed=3)
    a, b = _net(1), _net(2, mask_planes=True)  # members may read different planes
    policy = EnsemblePolicy([a, b])
    td = env.reset()
    for _ in range(4):
        mask = td["action_mask"]
        mean = (masked_logits(a.policy_logits(td["height_map"], td["buffer"]), mask).log_softmax(-1)
                + masked_logits(b.policy_logits(td["height_map"], td["buffer"], mask),
                                mask).log_softmax(-1)) / 2
        action = policy(td.clone())["action"]
        assert torch.equal(action, mean.argmax(-1))
        assert bool(mask.gather(-1, action[:, None]).all())  # only feasible moves
        td = env.step(td.set("action", action))["next"]


def test_ensemble_of_copies_plays_as_the_network(tmp_path):
    torch.manual_seed(4)
    path = save_checkpoint(tmp_path / "net.pt", PackingNet(EnvShape((10, 10, 10)), "tiny"))
    data = load_dataset("cut1", first=0, num=4, seed=5)
    alone = evaluate("network", data, policy_kwargs={"checkpoint": str(path)})
    twice = evaluate("ensemble", data,
                     policy_kwargs={"checkpoints": [str(path), str(path)]})
    assert torch.equal(alone.utilization, twice.utilization)


def test_ensemble_names_what_is_wrong(tmp_path):
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4))
    with pytest.raises(ValueError, match="at least two networks"):
        EnsemblePolicy([_net(0)])
    with pytest.raises(ValueError, match="member 1 is for"):
        EnsemblePolicy([_net(0), PackingNet(EnvShape((4, 4, 4), buffer_size=2), "tiny")])
    with pytest.raises(ValueError, match="needs a list of checkpoints"):
        make_policy("ensemble", env, checkpoints="one.pt")
    other = save_checkpoint(tmp_path / "b2.pt", PackingNet(EnvShape((4, 4, 4), buffer_size=2), "tiny"))
    with pytest.raises(ValueError, match="buffer_size=2"):
        make_policy("ensemble", env, checkpoints=[str(other), str(other)])
