"""The network's policy averaged over the bin's symmetries: a distribution over the
feasible actions, exactly equivariant, the plain policy for the identity alone."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from rlpack.envs import PackingEnv
from rlpack.models import NetworkPolicy, from_env, masked_logits
from rlpack.models.averaging import symmetry_averaged_probs
from rlpack.policies import make_policy
from rlpack.transforms import apply_symmetry


def _midway(bin_size, buffer_size, rotations, steps=3, batch=4):
    """States a few first-fit placements into an episode (uneven height maps)."""
    env = PackingEnv(batch_size=batch, bin_size=bin_size, buffer_size=buffer_size,
                     rotations=rotations, size_range=(1, 3), seed=5)
    td = env.reset()
    policy = make_policy("first-fit", env)
    for _ in range(steps):
        td = env.step(policy(td))["next"]
    return env, td


def _probs(net, td):
    return symmetry_averaged_probs(net, td["height_map"], td["buffer"], td["action_mask"])


@pytest.mark.parametrize("rotations", [0, 1])
def test_averaged_policy_is_a_distribution_over_feasible_actions(rotations):
    env, td = _midway((5, 5, 6), 2, rotations)
    probs = _probs(from_env(env, "tiny"), td)
    mask = td["action_mask"]
    assert torch.all(probs[~mask] == 0)
    assert torch.allclose(probs.sum(-1), torch.ones(len(probs)), atol=1e-6)


@pytest.mark.parametrize("h", range(8))
def test_averaged_policy_is_equivariant(h):
    env, td = _midway((5, 5, 6), 2, 1)
    net = from_env(env, "tiny")
    state = TensorDict(height_map=td["height_map"], buffer=td["buffer"],
                       action_mask=td["action_mask"], batch_size=td.batch_size)
    image = apply_symmetry(state, h, bin_size=(5, 5, 6), rotations=1)
    moved = apply_symmetry(TensorDict(buffer=state["buffer"], mcts_policy=_probs(net, state),
                                      batch_size=td.batch_size), h, bin_size=(5, 5, 6), rotations=1)
    assert torch.allclose(_probs(net, image), moved["mcts_policy"], atol=1e-6)


def test_identity_alone_is_the_plain_policy():
    env, td = _midway((5, 5, 6), 2, 1)
    net = from_env(env, "tiny")
    plain = masked_logits(net.policy_logits(td["height_map"], td["buffer"]),
                          td["action_mask"]).softmax(-1)
    one = symmetry_averaged_probs(net, td["height_map"], td["buffer"], td["action_mask"],
                                  elements=(0,))
    assert torch.allclose(one, plain.detach(), atol=1e-6)


def test_rectangular_bin_averages_over_the_shape_keeping_half():
    env, td = _midway((6, 5, 6), 1, 1)
    net = from_env(env, "tiny")
    full = _probs(net, td)  # the 4 even elements
    even = symmetry_averaged_probs(net, td["height_map"], td["buffer"], td["action_mask"],
                                   elements=(0, 2, 4, 6))
    assert torch.equal(full, even)
    with pytest.raises(ValueError, match="subset"):
        symmetry_averaged_probs(net, td["height_map"], td["buffer"], td["action_mask"],
                                elements=(1,))


def test_averaged_network_policy_plays_feasible_episodes():
    env = PackingEnv(batch_size=3, bin_size=(4, 4, 4), buffer_size=2, rotations=1,
                     size_range=(1, 2), seed=0)
    policy = NetworkPolicy(from_env(env, "tiny"), average_symmetries=True)
    td = env.rollout(100, policy, break_when_all_done=True)
    live = ~td["done"].squeeze(-1)  # a done row's action is not played
    assert td["action_mask"].gather(-1, td["action"][..., None]).squeeze(-1)[live].all()
    assert bool(td["next", "done"][:, -1].all())



def test_averaging_an_averaged_policy_changes_nothing():
    """The group average is a projection: a policy that is already exactly equivariant
    comes back unchanged, which holds only if each view is mapped back by its inverse."""
    env, td = _midway((5, 5, 6), 2, 1)
    net = from_env(env, "tiny")

    def averaged(height_map, buffer):  # unmasked: mass only where the item fits the walls
        everywhere = torch.ones(*height_map.shape[:-2], net.shape.num_actions, dtype=torch.bool)
        return symmetry_averaged_probs(net, height_map, buffer, everywhere)

    class Equivariant(torch.nn.Module):
        shape = net.shape

        def policy_logits(self, height_map, buffer, lookahead=None, action_mask=None):
            return averaged(height_map, buffer).clamp_min(1e-30).log()

    mask = td["action_mask"]
    expected = averaged(td["height_map"], td["buffer"]) * mask
    expected = expected / expected.sum(-1, keepdim=True)
    again = symmetry_averaged_probs(Equivariant(), td["height_map"], td["buffer"], mask)
    assert torch.allclose(again, expected, atol=1e-5)
