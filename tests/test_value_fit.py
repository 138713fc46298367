"""Value networks for the search's leaves: episode labels, the fit, the utilisation leaves."""

from __future__ import annotations

import pathlib
import runpy

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from rlpack.algorithms.value_fit import (DepartingPolicy, after_departures, fit_sibling_differences, fit_value,
                                         policy_episodes, sibling_error, sibling_groups, value_error)
from rlpack.data import make_sequences, pad_sequences
from rlpack.envs import PackingEnv
from rlpack.evaluation import Dataset, evaluate
from rlpack.models import (VALUE_TARGET, NetConfig, NetworkPolicy, from_env, load_value_network, masked_logits,
                           make_policy_value, observation_keys, save_checkpoint)
from rlpack.planners import MCTS, make_mcts
from rlpack.policies import make_policy

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = dict(bin_size=(4, 4, 4), buffer_size=1, rotations=0, rules="paper")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _sequences(num: int = 6) -> list[torch.Tensor]:
    return make_sequences("rs", num, seed=3, bin_size=(4, 4, 4), size_range=(1, 2), length=30)


def test_episode_labels_are_the_utilisation_each_episode_ends_at():
    """Every decision of an episode carries that episode's final utilisation (as the
    evaluation measures it), and an episode has one decision per packed item."""
    seqs = _sequences()
    env = PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)
    data = policy_episodes(env, make_policy("first-fit", env), ["height_map", "buffer"])
    result = evaluate("first-fit", Dataset("rs", list(range(len(seqs))), seqs, "rs"), **TINY)
    counts = torch.bincount(data["episode"], minlength=len(seqs))
    assert counts.tolist() == result.packed_items.tolist()
    for row in range(len(seqs)):
        labels = data["final_utilization"][data["episode"] == row]
        assert torch.allclose(labels, torch.full_like(labels, float(result.utilization[row])))
    first = data["episode"] == 0  # the states are the episode's, in order: heights only grow
    assert (data["height_map"][first].sum((-2, -1)).diff() >= 0).all()


def test_departing_policy_leaves_the_argmax_once_at_its_decision_and_labels_only_after_it():
    """Each row plays the network's argmax but at its departing decision, where it takes
    another of the network's top choices; the kept labels are the decisions after it (all
    of an episode that never departs), and each is that episode's final utilisation."""
    seqs = _sequences(4)
    env = PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)
    net = from_env(env, "tiny")
    greedy = NetworkPolicy(net)
    departures = torch.tensor([0, 2, -1, 100])
    away = DepartingPolicy(net, departures, considered=3, seed=1)
    td, steps = env.reset(), 0
    while not td["done"].all():
        live = ~td["done"].reshape(-1)
        mine, argmax = away(td.clone())["action"], greedy(td.clone())["action"]
        differs = (mine != argmax) & live
        assert differs.tolist() == ((departures == steps) & live).tolist()
        top = masked_logits(net.policy_logits(td["height_map"], td["buffer"]), td["action_mask"]).topk(3)
        assert bool((top.indices[:, 1:] == mine[:, None]).any(-1)[differs].all())
        td = env.step(td.set("action", mine))["next"]  # one draw a decision, as below
        steps += 1
    env = PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)
    data = policy_episodes(env, DepartingPolicy(net, departures, considered=3, seed=1),
                           observation_keys(net))
    kept = after_departures(data, departures)
    counts = torch.bincount(data["episode"], minlength=4)
    assert torch.bincount(kept["episode"], minlength=4).tolist() == [
        int(counts[0]) - 1, int(counts[1]) - 3, int(counts[2]), int(counts[3])]
    final = td["packed_volume"].reshape(-1).float() / 64
    assert torch.equal(kept["final_utilization"], final[kept["episode"]])
    with pytest.raises(ValueError, match="considered must be >= 2"):
        DepartingPolicy(net, departures, considered=1)


def test_sibling_copies_share_their_past_and_differ_by_one_choice():
    """Copy k of an episode is the network's argmax play but for its k-th choice at the
    row's departing decision: the copies' states agree up to it, each group holds the
    states that choice led to, copy 0 is the network's own episode, and a copy is absent
    where its choice did not exist or its episode ended there."""
    seqs = _sequences(5)
    make_env = lambda: PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)  # noqa: E731
    torch.manual_seed(1)  # the network's weights: the same whatever ran before
    net = from_env(make_env(), "tiny")
    keys = observation_keys(net)
    departures = torch.tensor([0, 1, 3, 2, 50])
    groups, later = sibling_groups(make_env, net, keys, departures, considered=3)
    assert groups.shape == (5, 3) and not groups["present"][4].any()  # row 4 never got there
    own = policy_episodes(make_env(), NetworkPolicy(net), keys)
    final = torch.zeros(5).index_put_((own["episode"],), own["final_utilization"])
    assert torch.equal(groups["final_utilization"][:, 0], final)  # copy 0 is the network's play
    checked, own_went_on = 0, set()  # a group needs the network's own choice (copy 0) to go on
    for k in range(3):  # the k-th choice at the departure, by hand
        env = make_env()
        td = env.reset()
        while not td["done"].all():
            logits = masked_logits(net.policy_logits(*(td[key] for key in keys)), td["action_mask"])
            ranked = logits.topk(3).indices
            at = (td["packed_items"].reshape(-1) == departures) & (td["action_mask"].sum(-1) > k)
            td = env.step(td.set("action", torch.where(at, ranked[:, k], ranked[:, 0])))["next"]
            for row in (at & ~td["done"].reshape(-1)).nonzero().flatten().tolist():
                own_went_on |= {row} if k == 0 else set()
                assert bool(groups["present"][row, k]) == (row in own_went_on)
                if row not in own_went_on:
                    continue
                assert torch.equal(groups["height_map"][row, k], td["height_map"][row])
                assert torch.equal(groups["buffer"][row, k], td["buffer"][row])
                checked += 1
        present = groups["present"][:, k]
        expected = td["packed_volume"].reshape(-1).float() / 64
        assert torch.equal(groups["final_utilization"][:, k][present], expected[present])
    assert checked >= 10 and set(later.keys()) >= {"final_utilization", "episode", "step", *keys}


def test_fitting_siblings_differences_ranks_them_better_on_their_own_groups():
    seqs = make_sequences("rs", 48, seed=5, bin_size=(4, 4, 4), size_range=(1, 2), length=30)
    make_env = lambda: PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)  # noqa: E731
    net = from_env(make_env(), "tiny")
    groups, _ = sibling_groups(make_env, net, observation_keys(net),
                               torch.randint(0, 6, (48,), generator=torch.Generator().manual_seed(0)), 3)
    before = sibling_error(net, groups)
    stats = fit_sibling_differences(net, groups, epochs=30, batch_size=16, lr=3e-3,
                                    generator=torch.Generator().manual_seed(0))
    after = sibling_error(net, groups)
    assert after["mse"] < before["mse"] and stats["value/groups"] == before["groups"]
    assert 0.0 <= after["network_agrees"] <= 1.0 and 0.0 <= after["best_agrees"] <= 1.0
    with pytest.raises(ValueError, match="difference_weight"):
        fit_sibling_differences(net, groups, epochs=1, difference_weight=-1.0)


def test_fit_moves_the_value_only_and_lowers_its_error():
    seqs = _sequences(8)
    env = PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)
    net = from_env(env, "tiny")
    data = policy_episodes(env, make_policy("first-fit", env), observation_keys(net))
    policy_before = {k: v.clone() for k, v in net.state_dict().items() if k.startswith("policy_")}
    before = value_error(net, data)["mse"]
    stats = fit_value(net, data, epochs=30, batch_size=32, lr=3e-3, generator=torch.Generator().manual_seed(0))
    assert stats["value/samples"] == data.shape[0] and stats["value/updates"] > 0
    assert value_error(net, data)["mse"] < before / 4
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in policy_before.items())


def test_the_value_starts_at_the_labels_mean_everywhere():
    from rlpack.algorithms.value_fit import start_at_mean

    seqs = _sequences(3)
    env = PackingEnv(batch_size=len(seqs), sequences=pad_sequences(seqs), **TINY)
    net = from_env(env, "tiny")
    data = policy_episodes(env, make_policy("first-fit", env), observation_keys(net))
    start_at_mean(net, data["final_utilization"])
    value = net.state_value(data["height_map"], data["buffer"]).reshape(-1)
    assert torch.allclose(value, data["final_utilization"].mean().expand_as(value), atol=1e-5)


def test_fit_refuses_a_shared_trunk_and_bad_settings():
    env = PackingEnv(batch_size=1, **TINY)
    shared = from_env(env, NetConfig.preset("tiny", shared_trunk=True))
    data = policy_episodes(env, make_policy("first-fit", env), observation_keys(shared))
    with pytest.raises(ValueError, match="shares its trunk"):
        fit_value(shared, data, epochs=1)
    with pytest.raises(ValueError, match="epochs"):
        fit_value(from_env(env, "tiny"), data, epochs=0)


class _Filled(TensorDictModuleBase):
    """A stand-in value: the share of the bin under the height map (what is filled so far)."""

    in_keys = ["height_map"]
    out_keys = ["state_value"]

    def forward(self, td):
        hm = td.get("height_map")
        return td.set("state_value", hm.sum((-2, -1)).float().unsqueeze(-1) / 64.0)


class _Counting(TensorDictModuleBase):
    def __init__(self, module):
        super().__init__()
        self.module, self.in_keys, self.out_keys, self.calls = module, module.in_keys, module.out_keys, 0

    def forward(self, td):
        self.calls += 1
        return self.module(td)


def test_utilization_leaves_score_the_estimate_against_the_roots_without_rollouts():
    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), buffer_size=2, generator="rs",
                     size_range=(1, 2), seed=0)
    prior = _Counting(make_policy_value(from_env(env, "tiny").eval())[0])
    planner = MCTS(env, simulations=6, prior_net=prior, rollout_policy="prior", rollout_temperature=0.0,
                   leaf_eval="utilization", value_net=_Filled(), seed=0)
    td = env.reset()
    for _ in range(2):  # a root with something packed
        td = env.step(make_policy("first-fit", env)(td))["next"]
    prior.calls = 0
    tree, base = planner.search(td.clone())
    filled = td["height_map"].sum((-2, -1)).double()
    assert torch.equal(base, filled)  # the baseline is the root's own estimate, x V
    assert prior.calls <= 2 + planner.simulations  # root prior, baseline move, one per new leaf
    # every root child's score is the leaf's estimate minus the root's: > 0 once an item is
    # placed (the stand-in grows with what is under the height map)
    visited = tree.children_visits[:, 0] > 0
    assert visited.any() and (tree.node_values[:, 0] > 0).all()
    out = planner(td.clone())
    assert out["action_mask"].gather(1, out["action"][:, None]).all()


def test_mixed_leaves_score_the_lambda_mix_of_the_value_and_a_rollout():
    """AlphaGo's mixed leaves: the baseline and every leaf's score are ``(1 - lambda)`` x the
    utilisation leaves' + ``lambda`` x the rollout leaves' (greedy rollouts: the same
    draws give the same rollouts), and the search still acts feasibly."""
    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), buffer_size=2, generator="rs",
                     size_range=(1, 2), seed=0)
    prior = make_policy_value(from_env(env, "tiny").eval())[0]

    def planner(leaf_eval, **kwargs):
        return MCTS(env, simulations=6, prior_net=prior, rollout_policy="prior", rollout_temperature=0.0,
                    leaf_eval=leaf_eval, value_net=_Filled(), paired_baseline=False, seed=0, **kwargs)

    td = env.reset()
    for _ in range(2):
        td = env.step(make_policy("first-fit", env)(td))["next"]
    mixed, value, rollouts = planner("mixed", leaf_mix=0.25), planner("utilization"), planner("rollout")
    bases = [p.search(td.clone())[1] for p in (mixed, value, rollouts)]
    assert torch.allclose(bases[0], 0.75 * bases[1] + 0.25 * bases[2])
    base_value, base_rollout = torch.tensor([3.0, 5.0]).double(), torch.tensor([7.0, 2.0]).double()
    scores = [mixed._evaluate(td.clone(), 0.75 * base_value + 0.25 * base_rollout),
              value._evaluate(td.clone(), base_value), rollouts._evaluate(td.clone(), base_rollout)]
    assert torch.allclose(scores[0], 0.75 * scores[1] + 0.25 * scores[2])
    assert not torch.allclose(scores[1], scores[2])  # the mix is not trivially one of them
    out = mixed(td.clone())
    assert out["action_mask"].gather(1, out["action"][:, None]).all()
    assert "leaf_mix=0.25" in mixed.extra_repr()
    with pytest.raises(ValueError, match="leaf_mix must be in"):
        planner("mixed", leaf_mix=1.5)
    with pytest.raises(ValueError, match="needs a value_net"):
        MCTS(env, leaf_eval="mixed")


def test_make_mcts_reads_a_value_file_and_refuses_others(tmp_path):
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4), generator="rs", size_range=(1, 2), seed=0)
    net = from_env(env, "tiny")
    plain = save_checkpoint(tmp_path / "net.pt", net)
    value = save_checkpoint(tmp_path / "value.pt", net, value_target=VALUE_TARGET)
    planner = make_mcts(env, simulations=3, rollout_policy="prior", checkpoint=plain,
                        leaf_eval="utilization", value_checkpoint=value)
    assert planner.leaf_eval == "utilization" and planner.value_net is not None
    assert planner(env.reset())["action"].shape == (1,)
    root = env.reset()
    assert load_value_network(value).state_value(root["height_map"], root["buffer"]).shape == (1, 1)
    with pytest.raises(ValueError, match="not a value file"):
        make_mcts(env, checkpoint=plain, leaf_eval="utilization", value_checkpoint=plain)
    with pytest.raises(ValueError, match="go together"):
        make_mcts(env, checkpoint=plain, leaf_eval="utilization")
    with pytest.raises(ValueError, match="go together"):
        make_mcts(env, checkpoint=plain, value_checkpoint=value)
    mixed = make_mcts(env, simulations=3, rollout_policy="prior", checkpoint=plain, leaf_eval="mixed",
                      value_checkpoint=value, leaf_mix=0.5)
    assert mixed.leaf_eval == "mixed" and mixed.leaf_mix == 0.5 and mixed.value_net is not None
    with pytest.raises(ValueError, match="go together"):
        make_mcts(env, checkpoint=plain, leaf_eval="mixed")
    with pytest.raises(ValueError, match="needs a value_net"):
        MCTS(env, leaf_eval="utilization")


def test_fit_value_recipe_writes_a_value_file_the_search_reads(tmp_path, capsys):
    ns = runpy.run_path(str(ROOT / "recipes" / "fit_value.py"), run_name="recipe")
    out = tmp_path / "value.pt"
    fit = ns["main"](["--cell", "cut2_k0_b3", "--episodes", "2", "--valid", "1", "--epochs", "1",
                      "--out", str(out)])
    assert fit["episodes"] == 2 and "held-out mse" in capsys.readouterr().out
    from rlpack.models import load_checkpoint

    data = load_checkpoint(out)
    assert data["value_target"] == VALUE_TARGET and data["cell"] == "cut2_k0_b3"
    assert data["command"].startswith("python recipes/fit_value.py --cell cut2_k0_b3")
    assert load_value_network(out) is not None
    assert ns["SEED"] not in (0, 1000003, 424242)  # neither training's, held-out's nor the sweep's


def _fit_recipe(tmp_path, *args: str):
    """``recipes/fit_value.py`` with ``args`` and one epoch into ``tmp_path``: (its namespace,
    its figures, the file it wrote)."""
    ns = runpy.run_path(str(ROOT / "recipes" / "fit_value.py"), run_name="recipe")
    out = tmp_path / "value.pt"
    return ns, ns["main"]([*args, "--epochs", "1", "--out", str(out)]), out


def test_fit_value_recipe_can_label_the_search_own_play(tmp_path):
    ns, fit, out = _fit_recipe(tmp_path, "--cell", "rs_k0_b1", "--player", "search", "--simulations", "2",
                               "--episodes", "1", "--valid", "1")
    assert fit["player"] == "search" and fit["simulations"] == 2
    assert load_value_network(out) is not None
    with pytest.raises(SystemExit):
        ns["main"](["--cell", "rs_k0_b1", "--player", "search", "--simulations", "0"])


def test_fit_value_recipe_can_fit_siblings_differences(tmp_path, capsys):
    ns, fit, out = _fit_recipe(tmp_path, "--cell", "cut1_k0_b1", "--player", "siblings", "--episodes", "4",
                               "--valid", "3", "--depart-within", "3")
    assert fit["player"] == "siblings" and fit["difference_weight"] == ns["DIFFERENCE_WEIGHT"]
    assert {"held_out_siblings_before", "held_out_siblings", "siblings_fit"} <= set(fit) and fit["sibling_epochs"] == 1
    assert "held-out siblings after the siblings' fit" in capsys.readouterr().out
    assert load_value_network(out) is not None
    with pytest.raises(SystemExit):
        ns["main"](["--cell", "cut1_k0_b1", "--player", "siblings", "--difference-weight", "-1"])


def test_fit_value_recipe_can_add_episodes_with_one_departure(tmp_path, capsys):
    ns, fit, out = _fit_recipe(tmp_path, "--cell", "cut1_k0_b1", "--player", "departures", "--episodes", "3",
                               "--valid", "1", "--depart-within", "4")
    assert fit["player"] == "departures" and (fit["depart_within"], fit["considered"]) == (4, 4)
    assert "after a departure" in capsys.readouterr().out and load_value_network(out) is not None
    with pytest.raises(SystemExit):
        ns["main"](["--cell", "cut1_k0_b1", "--player", "departures", "--considered", "1"])


def test_sibling_ranking_recipe_measures_a_value_file_against_the_network(tmp_path, capsys):
    ns = runpy.run_path(str(ROOT / "recipes" / "sibling_ranking.py"), run_name="recipe")
    value = tmp_path / "value.pt"
    runpy.run_path(str(ROOT / "recipes" / "fit_value.py"), run_name="recipe")["main"](
        ["--cell", "rs_k0_b1", "--episodes", "2", "--valid", "1", "--epochs", "1", "--out", str(value)])
    out = tmp_path / "ranking.json"
    rows = ns["main"](["--cells", "rs_k0_b1", "--values", str(value), "--groups", "4",
                       "--depart-within", "3", "--out", str(out)])
    assert len(rows) == 1 and 0.0 <= rows[0]["network_agrees"] <= 1.0
    assert "vs" in capsys.readouterr().out and out.exists()
    assert ns["SEED"] not in (0, 1000003, 424242, 91000011)
    with pytest.raises(SystemExit):
        ns["main"](["--cells", "rs_k0_b1", "cut1_k0_b1", "--values", str(value)])

