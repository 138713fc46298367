"""AlphaBPP's RL stage: paired greedy/sampled episodes, the self-critical loss, the stage's state."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from rlpack.algorithms.alphabpp import AlphaBPP, AlphaBPPConfig
from rlpack.algorithms.imitation import fit_policy
from rlpack.algorithms.self_critical import paired_episodes, self_critical_loss
from rlpack.data import make_sequences
from rlpack.envs import PackingEnv
from rlpack.evaluation import Dataset, evaluate
from rlpack.models import NetworkPolicy, from_env
from rlpack.training import load_checkpoint
from rlpack.training.loop import train

BIN = (4, 4, 4)
ENV = {"bin_size": BIN}
TINY = dict(bin_size=BIN, size_range=(1, 2), data="cut1", eval_data="cut1", num_envs=2,
            net_width=8, net_depth=2, simulations=4, steps_per_iteration=2, batch_size=16,
            min_replay=16, updates_per_iteration=1, replay_size=1024, eval_num=2, eval_every=0,
            wandb="disabled", progress=False, rl_iterations=2, rl_sequences=3, rl_samples=2,
            precision="float32")


def _net(seed: int = 0):
    torch.manual_seed(seed)
    return from_env(PackingEnv(batch_size=1, bin_size=BIN, size_range=(1, 2)), "tiny")


def _sequences(num: int = 4):
    return make_sequences("cut1", num, seed=11, bin_size=BIN, size_range=(1, 2))


def test_greedy_rows_score_what_the_greedy_network_scores():
    net, seqs = _net(), _sequences()
    _, stats = paired_episodes(net, seqs, samples=2, env_kwargs=ENV,
                               generator=torch.Generator().manual_seed(0))
    greedy = evaluate(NetworkPolicy(net), Dataset("cut1", list(range(4)), seqs, "cut1", 11),
                      bin_size=BIN)
    assert stats["rl/greedy_return"] == pytest.approx(10 * float(greedy.utilization.mean()))


def test_advantages_are_paired_per_sequence_and_cover_every_sampled_step():
    net, seqs = _net(), _sequences(3)
    batch, stats = paired_episodes(net, seqs, samples=3, env_kwargs=ENV,
                                   generator=torch.Generator().manual_seed(1))
    # every sampled decision is feasible; greedy decisions are not in the batch
    assert batch["action_mask"].gather(1, batch["action"][:, None]).all()
    # one greedy and three sampled episodes per sequence, each at most one step per item
    assert batch.shape[0] < stats["rl/steps"] <= 4 * sum(len(s) for s in seqs)
    # one advantage per sampled episode, and they average to sampled minus greedy return
    episodes = torch.unique(batch["episode"])
    assert len(episodes) == 9 and not bool((episodes % 4 == 0).any())
    per_episode = [batch["advantage"][batch["episode"] == e] for e in episodes]
    assert all(bool((a == a[0]).all()) for a in per_episode)
    mean = float(torch.stack([a[0] for a in per_episode]).double().mean())
    assert mean == pytest.approx(stats["rl/sampled_return"] - stats["rl/greedy_return"], abs=1e-5)


def test_leave_one_out_baseline_scores_each_sample_against_the_others():
    net, seqs = _net(), _sequences(3)
    runs = {b: paired_episodes(net, seqs, samples=3, env_kwargs=ENV, baseline=b,
                               generator=torch.Generator().manual_seed(1))[0]
            for b in ("greedy", "samples")}
    # the same seed plays the same episodes; only what they are scored against differs
    assert torch.equal(runs["greedy"]["action"], runs["samples"]["action"])
    episodes = torch.unique(runs["greedy"]["episode"])
    first = {b: torch.stack([t["advantage"][t["episode"] == e][0] for e in episodes]).double()
             for b, t in runs.items()}
    # greedy: R_i - R_greedy; so R_i - mean of the other two = that minus their mean
    vs_greedy = first["greedy"].view(3, 3)
    others = (vs_greedy.sum(1, keepdim=True) - vs_greedy) / 2
    assert torch.allclose(first["samples"].view(3, 3), vs_greedy - others, atol=1e-5)
    assert torch.allclose(first["samples"].view(3, 3).sum(1), torch.zeros(3, dtype=torch.double),
                          atol=1e-5)
    with pytest.raises(ValueError, match="samples >= 2"):
        paired_episodes(net, seqs, samples=1, env_kwargs=ENV, baseline="samples",
                        generator=torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match="rl_baseline"):
        AlphaBPPConfig(**{**TINY, "rl_samples": 1, "rl_baseline": "samples"})


def test_a_policy_without_choice_has_zero_advantage_and_zero_loss():
    net, seqs = _net(), _sequences(2)
    ramp = -1e4 * torch.arange(net.shape.num_actions, dtype=torch.float32)
    # logits falling steeply with the action index: sampling always gives the argmax
    net.policy_logits = lambda height_map, buffer: ramp.expand(height_map.shape[0], -1)
    batch, stats = paired_episodes(net, seqs, samples=2, env_kwargs=ENV,
                                   generator=torch.Generator().manual_seed(0))
    assert stats["rl/sampled_return"] == stats["rl/greedy_return"]
    assert torch.count_nonzero(batch["advantage"]) == 0
    assert float(self_critical_loss(net, batch, episodes=4)) == 0.0


def test_loss_against_hand_computed_uniform_policy():
    net, seqs = _net(), _sequences(2)
    batch, _ = paired_episodes(net, seqs, samples=2, env_kwargs=ENV,
                               generator=torch.Generator().manual_seed(0))
    with torch.no_grad():  # all logits 0: log p = -log(number of feasible actions)
        for p in net.policy_parameters():
            p.zero_()
    feasible = batch["action_mask"].sum(-1).double()
    expected = float((batch["advantage"].double() * feasible.log()).sum() / 4)
    assert float(self_critical_loss(net, batch, episodes=4)) == pytest.approx(expected, rel=1e-5)


def test_rl_stage_runs_first_then_the_search_and_survives_a_checkpoint():
    cfg = AlphaBPPConfig(**TINY)
    algo = AlphaBPP(cfg)
    value_before = [p.clone() for p in algo.net.value_parameters()]
    first = algo.iteration(0)
    assert first["rl/iterations"] == 1 and algo.frames == first["rl/steps"]
    assert all(torch.equal(a, b) for a, b in zip(value_before, algo.net.value_parameters()))
    state = algo.state_dict()
    again = AlphaBPP(cfg)
    again.load_state_dict(state)
    assert again.rl_done == 1
    second = again.iteration(1)
    assert second["rl/iterations"] == 2
    assert "rl/iterations" not in again.iteration(2)  # the stage is over: a search iteration
    for a in (algo, again):
        a.close()


def test_rl_sequences_continue_the_stream_after_a_resume():
    algo = AlphaBPP(AlphaBPPConfig(**TINY))
    first = algo._rl_sequences()
    algo.rl_done = 1
    second = algo._rl_sequences()
    assert not any(torch.equal(a, b) for a in first for b in second)
    algo.close()


def test_pretrain_is_checkpointed_at_once(tmp_path):
    cfg = AlphaBPPConfig(**{**TINY, "rl_iterations": 0, "pretrain_teacher": "first-fit",
                            "pretrain_episodes": 8, "pretrain_epochs": 1, "iterations": 1,
                            "checkpoint_every": 100, "run_dir": str(tmp_path / "run")})
    algo = AlphaBPP(cfg)
    assert algo.checkpoint_due() is False
    algo.iteration(0)
    assert algo.checkpoint_due() is True and algo.checkpoint_due() is False
    algo.close()
    cfg = AlphaBPPConfig(**{**cfg.__dict__, "iterations": 2, "run_dir": str(tmp_path / "run2")})
    algo = AlphaBPP(cfg)
    try:
        train(algo, cfg)
    finally:
        algo.close()
    assert load_checkpoint(tmp_path / "run2" / "checkpoint.pt")["iteration"] == 2


def test_fit_policy_lr_decay_and_rl_config_errors():
    with pytest.raises(ValueError, match="lr_decay"):
        fit_policy(_net(), None, epochs=1, lr_decay=0.0)
    for field, value in [("rl_sequences", 0), ("rl_samples", 0), ("rl_lr", 0.0),
                         ("rl_iterations", -1), ("pretrain_lr_decay", 1.5), ("rl_average", 1.0),
                         ("rl_lr_step", 0), ("rl_lr_gamma", 0.0), ("rl_lr_gamma", 1.5)]:
        with pytest.raises(ValueError, match=field):
            AlphaBPPConfig(**{**TINY, field: value})
    assert math.isclose(AlphaBPPConfig().rl_lr, 2e-5)


def test_leaving_out_zero_advantage_decisions_changes_neither_loss_nor_gradient():
    net, seqs = _net(), _sequences(4)
    batch, _ = paired_episodes(net, seqs, samples=3, env_kwargs=ENV,
                               generator=torch.Generator().manual_seed(2))
    batch.set("advantage", torch.where(batch["episode"] % 2 == 0, 0.0, batch["advantage"]))
    assert 0 < torch.count_nonzero(batch["advantage"]) < batch.shape[0]
    loss = self_critical_loss(net, batch, episodes=12)
    grads = torch.autograd.grad(loss, list(net.policy_parameters()))
    logits = net.policy_logits(batch["height_map"], batch["buffer"])
    log_p = torch.log_softmax(logits.masked_fill(~batch["action_mask"], -torch.inf), -1)
    full = -(batch["advantage"] * log_p.gather(1, batch["action"][:, None]).squeeze(1)).sum() / 12
    full_grads = torch.autograd.grad(full, list(net.policy_parameters()))
    assert float(loss) == pytest.approx(float(full), rel=1e-5)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(grads, full_grads))


def test_a_batch_of_zero_advantages_still_gives_a_zero_gradient_for_the_optimiser():
    net, seqs = _net(), _sequences(2)
    batch, _ = paired_episodes(net, seqs, samples=2, env_kwargs=ENV,
                               generator=torch.Generator().manual_seed(0))
    batch.set("advantage", torch.zeros_like(batch["advantage"]))
    self_critical_loss(net, batch, episodes=4).backward()
    assert all(p.grad is not None and not p.grad.any() for p in net.policy_parameters())


def test_rl_step_decays_with_the_update_count_and_a_restored_run_keeps_the_schedule():
    cfg = AlphaBPPConfig(**{**TINY, "rl_iterations": 5, "rl_lr": 1e-3, "rl_lr_step": 2,
                            "rl_lr_gamma": 0.5})
    run = AlphaBPP(cfg)
    steps = [run.iteration(i)["rl/lr"] for i in range(3)]
    assert steps == pytest.approx([1e-3, 1e-3, 5e-4])
    again = AlphaBPP(cfg)  # (a copy: optimizer state dicts hold the live moment tensors)
    again.load_state_dict(copy.deepcopy(run.state_dict()))
    assert again.rl_lr() == run.rl_lr() == pytest.approx(5e-4)  # update 3 of 5
    assert again.iteration(3)["rl/lr"] == run.iteration(3)["rl/lr"]
    assert all(torch.equal(a, b) for a, b in zip(_policy_weights(again.net), _policy_weights(run.net)))
    assert run.iteration(4)["rl/lr"] == pytest.approx(2.5e-4)
    for a in (run, again):
        a.close()


def _policy_weights(net):
    return [p.detach().clone() for p in net.policy_parameters()]


def test_rl_average_is_a_moving_average_that_changes_no_update_and_ends_in_the_network():
    live = AlphaBPP(AlphaBPPConfig(**{**TINY, "rl_iterations": 3}))
    avg = AlphaBPP(AlphaBPPConfig(**{**TINY, "rl_iterations": 3, "rl_average": 0.5}))
    assert avg.scored_network() is not avg.net
    seen = []
    for i in range(2):
        live.iteration(i), avg.iteration(i)
        seen.append(_policy_weights(avg.net))
        assert all(torch.equal(a, b) for a, b in zip(_policy_weights(live.net), seen[-1]))
    # EMA at decay 0.5: its first update copies, the second halves the way
    expect = [0.5 * a + 0.5 * b for a, b in zip(*seen)]
    assert all(torch.allclose(a, b) for a, b in zip(_policy_weights(avg.scored_network()), expect))
    scores = avg.evaluate()
    assert {"utilization", "live_utilization"} <= set(scores)
    # a checkpoint keeps the average; one without it starts the average at the loaded weights
    again = AlphaBPP(avg.cfg)
    again.load_state_dict(avg.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(_policy_weights(again.scored_network()), expect))
    plain = AlphaBPP(avg.cfg)
    plain.load_state_dict(live.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(_policy_weights(plain.scored_network()), seen[-1]))
    # the stage's last update hands the average to the network (a search stage starts from it)
    avg.iteration(2)
    assert avg.rl_average is None and avg.scored_network() is avg.net
    assert not any(torch.equal(a, b) for a, b in zip(_policy_weights(avg.net), _policy_weights(live.net)))
    for a in (live, avg, again, plain):
        a.close()
