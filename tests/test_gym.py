"""The gymnasium wrapper: registration, check_env, spaces, seeding, and the same steps as the core."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from rlpack.envs import PackingEnv, core
from rlpack.envs.gym import ENV_ID, OnlinePackingEnv

CONFIGS = {
    "default": dict(),
    "b3k1n2-cut2": dict(buffer_size=3, rotations=1, lookahead=2, generator="cut2", seed=1),
    "rect-b2k5-zhao": dict(bin_size=(6, 8, 5), buffer_size=2, rotations=5, rules="zhao2021",
                           size_range=(1, 4), sequence_length=30),
}


def masked_episode(env, seed: int | None, rng: np.random.Generator, options: dict | None = None):
    """Play one episode with random feasible actions: (actions, observations, rewards, infos)."""
    obs, info = env.reset(seed=seed, options=options)
    actions, observations, rewards, infos = [], [obs], [], [info]
    terminated = False
    while not terminated:
        action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(action)
        assert not truncated and not info["invalid_action"]
        actions.append(action)
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
    return actions, observations, rewards, infos


def test_make_by_id_after_import():
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, buffer_size=3, rotations=1, generator="cut2")
    assert isinstance(env.unwrapped, OnlinePackingEnv)
    assert env.action_space == gymnasium.spaces.Discrete(3 * 2 * 10 * 10)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"height_map", "buffer", "action_mask"} and obs in env.observation_space
    env.close()
    # "module:id" makes gymnasium import the module that registers the id
    gymnasium.make("rlpack.envs.gym:" + ENV_ID).close()


@pytest.mark.parametrize("name", CONFIGS)
def test_check_env(name):
    env = gymnasium.make(ENV_ID, **CONFIGS[name])
    check_env(env.unwrapped)
    env.close()


def test_spaces_and_observation():
    env = OnlinePackingEnv(bin_size=(6, 8, 5), buffer_size=2, rotations=1, lookahead=3)
    space = env.observation_space
    assert set(space) == {"height_map", "buffer", "lookahead", "action_mask"}
    assert space["height_map"].shape == (6, 8) and space["height_map"].high.max() == 5
    assert space["buffer"].shape == (2, 3) and space["lookahead"].shape == (3, 3)
    assert space["action_mask"].n == env.action_space.n == 2 * 2 * 6 * 8
    obs, info = env.reset(seed=0)
    assert obs in space and obs["action_mask"].dtype == np.int8
    mask = info.pop("action_mask")
    assert info == {"packed_items": 0, "packed_volume": 0, "utilization": 0.0, "invalid_action": False}
    assert mask.dtype == bool and np.array_equal(mask, obs["action_mask"].astype(bool))
    assert np.array_equal(env.action_masks(), obs["action_mask"].astype(bool))


def test_reset_seed_is_reproducible():
    env = OnlinePackingEnv(buffer_size=2, generator="rs", seed=0)
    first = masked_episode(env, 5, np.random.default_rng(1))
    env.reset()  # move the stream on
    again = masked_episode(env, 5, np.random.default_rng(1))
    assert first[0] == again[0] and first[2] == again[2]
    for a, b in zip(first[1] + first[3], again[1] + again[3]):
        assert all(np.array_equal(a[key], b[key]) for key in a)
    # without a seed the episodes take the source's sequences in order;
    # options={"sequence": i} plays sequence i of the source as given
    want = PackingEnv(batch_size=8, buffer_size=2, generator="rs", seed=0).reset()["buffer"].numpy()
    fresh = OnlinePackingEnv(buffer_size=2, generator="rs", seed=0)
    assert np.array_equal(fresh.reset()[0]["buffer"], want[0])
    assert np.array_equal(fresh.reset()[0]["buffer"], want[1])
    assert np.array_equal(env.reset(options={"sequence": 5})[0]["buffer"], want[5])
    assert np.array_equal(env.reset(options={"sequence": 2})[0]["buffer"], want[2])
    seeded = env.reset(seed=7)[0]["buffer"]
    assert np.array_equal(env.reset(seed=7)[0]["buffer"], seeded)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"sequnce": 1})


def test_episode_matches_the_core_env():
    kwargs = dict(buffer_size=3, rotations=1, lookahead=2, generator="cut2", seed=4)
    env = OnlinePackingEnv(**kwargs)
    actions, observations, rewards, infos = masked_episode(env, None, np.random.default_rng(3),
                                                           options={"sequence": 2})
    batched = PackingEnv(batch_size=1, **kwargs)
    batched.source.position = 2
    td = batched.reset()
    for action, obs, reward, info in zip(actions, observations[1:], rewards, infos[1:]):
        out = batched.step(td.set("action", torch.tensor([action])))["next"]
        for key in ("height_map", "buffer", "lookahead"):
            assert np.array_equal(obs[key], out[key][0].numpy()), key
        assert np.array_equal(obs["action_mask"], out["action_mask"][0].numpy().astype(np.int8))
        assert reward == pytest.approx(float(out["reward"][0, 0]))
        assert info["packed_volume"] == int(out["packed_volume"][0])
        td = out.exclude("reward")
    assert bool(td["done"].all())
    W, L, H = batched.bin_size
    assert sum(rewards) * W * L * H / 10 == pytest.approx(infos[-1]["packed_volume"])


def test_reset_on_a_file_wraps_and_a_seed_shuffles_it():
    env = OnlinePackingEnv(buffer_size=2, sequences=[[[s + 1, 1, 1]] * 2 for s in range(4)])

    def widths(n, **kwargs):
        return [int(env.reset(**(kwargs if i == 0 else {}))[0]["buffer"][0, 0]) for i in range(n)]

    assert widths(5) == [1, 2, 3, 4, 1]  # the file in order, wrapping around
    assert widths(4, options={"sequence": 3}) == [4, 2, 3, 4]  # sequence 3, then the stream goes on
    shuffled = widths(8, seed=1)
    assert sorted(shuffled[:4]) == [1, 2, 3, 4] and shuffled[4:] == shuffled[:4]  # each once per pass
    assert widths(4, seed=1) == shuffled[:4]


def test_infeasible_action_terminates_by_default():
    env = OnlinePackingEnv(bin_size=(4, 4, 4), sequences=[[[3, 3, 3], [1, 1, 1]]])
    obs, _ = env.reset(seed=0)
    bad = core.encode_action(0, 0, 2, 0, bin_size=(4, 4, 4), rotations=0)
    assert not obs["action_mask"][bad]
    obs, reward, terminated, truncated, info = env.step(bad)
    assert terminated and not truncated and reward == 0.0 and info["invalid_action"]
    assert not obs["height_map"].any() and info["packed_items"] == 0
    obs, reward, terminated, _, info = env.step(0)  # stepping a finished episode changes nothing
    assert terminated and reward == 0.0 and info["packed_items"] == 0


def test_infeasible_action_can_raise():
    env = OnlinePackingEnv(bin_size=(4, 4, 4), sequences=[[[3, 3, 3]]], invalid_action="raise")
    env.reset(seed=0)
    bad = core.encode_action(0, 0, 0, 3, bin_size=(4, 4, 4), rotations=0)
    with pytest.raises(ValueError, match=rf"infeasible or out-of-range action {bad}\b"):
        env.step(bad)
    with pytest.raises(ValueError, match=r"action 16\b"):
        env.step(16)
    obs, reward, terminated, _, info = env.step(np.int64(0))  # numpy integers are fine
    assert info["packed_items"] == 1 and terminated


def test_bad_arguments():
    env = OnlinePackingEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset()
    for action in (1.5, "3", [1, 2]):
        with pytest.raises(ValueError, match="one integer"):
            env.step(action)
    with pytest.raises(ValueError, match="single env"):
        OnlinePackingEnv(batch_size=2)
    with pytest.raises(ValueError, match="render_mode"):
        OnlinePackingEnv(render_mode="human")
    with pytest.raises(ValueError, match="buffer_size"):
        gymnasium.make(ENV_ID, buffer_size=0)


# ------------------------------------------------------------ other RL libraries
def test_fresh_interpreter_makes_the_env_by_module_and_id():
    """Gymnasium 1.x loads no plugin entry points: ``"module:id"`` imports rlpack on the way."""
    import subprocess
    import sys

    code = ("import gymnasium, sys; env = gymnasium.make('rlpack.envs:rlpack/OnlinePacking-v0'); "
            "obs, _ = env.reset(seed=0); print(sorted(obs), 'rlpack.envs' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "['action_mask', 'buffer', 'height_map'] True" in out.stdout


def _sb3_style_vec_env(env_id: str, n_envs: int, seed: int, **env_kwargs):
    """What Stable-Baselines3's ``make_vec_env`` does with an id (it is not a dependency):
    ``gymnasium.make(id, render_mode="rgb_array", **kwargs)``, a Monitor-like wrapper, and
    ``reset(seed=seed + i)`` for copy ``i``."""
    from gymnasium.wrappers import RecordEpisodeStatistics

    envs = [RecordEpisodeStatistics(gymnasium.make(env_id, render_mode="rgb_array", **env_kwargs))
            for _ in range(n_envs)]
    observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    return envs, observations


def test_sb3_make_vec_env_style_with_rgb_array_and_maskable_lookup():
    envs, observations = _sb3_style_vec_env(ENV_ID, 4, seed=0, buffer_size=2, generator="cut1")
    for env, obs in zip(envs, observations):
        # sb3-contrib's MaskablePPO finds the mask through the wrappers like this
        assert env.has_wrapper_attr("action_masks")
        mask = env.get_wrapper_attr("action_masks")()
        assert np.array_equal(mask, obs["action_mask"].astype(bool))
        assert np.array_equal(env.unwrapped.action_masks(), mask)
        frame = env.render()
        assert frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
        action = int(np.flatnonzero(mask)[0])
        _, _, _, _, info = env.step(action)
        assert np.array_equal(info["action_mask"], env.get_wrapper_attr("action_masks")())
        env.close()
    assert OnlinePackingEnv().render() is None  # render_mode None draws nothing
    assert OnlinePackingEnv.metadata["render_modes"] == ["rgb_array"]


def test_gymnasium_vector_api_sees_the_masks():
    envs = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", buffer_size=2)
    obs, infos = envs.reset(seed=0)
    masks = np.stack(envs.call("action_masks"))
    assert masks.shape == (3, 2 * 10 * 10) and masks.dtype == bool
    assert np.array_equal(infos["action_mask"], masks)
    assert np.array_equal(obs["action_mask"].astype(bool), masks)
    for _ in range(30):  # through automatic resets too
        actions = np.array([int(np.flatnonzero(m)[0]) if m.any() else 0 for m in infos["action_mask"]])
        obs, _, _, _, infos = envs.step(actions)
        assert np.array_equal(infos["action_mask"], np.stack(envs.call("action_masks")))
    envs.close()


def test_seeded_copies_get_their_own_sequence_streams():
    """Copies seeded 0..3 (as vectorised envs seed them) share no sequence in 1000 episodes each."""
    seen = {}
    for seed in range(4):
        env = OnlinePackingEnv(generator="cut2")
        for episode in range(1000):
            env.reset(seed=seed if episode == 0 else None)
            key = env._state["sequence"][0].numpy().tobytes()
            assert key not in seen, f"copy {seed} episode {episode} replays {seen[key]}"
            seen[key] = (seed, episode)
    again = OnlinePackingEnv(generator="cut2")
    again.reset(seed=2)
    again.reset()
    assert seen[again._state["sequence"][0].numpy().tobytes()] == (2, 1)  # one seed is reproducible


def test_observation_without_the_mask():
    env = OnlinePackingEnv(buffer_size=2, lookahead=1, mask_in_observation=False)
    assert set(env.observation_space) == {"height_map", "buffer", "lookahead"}
    obs, info = env.reset(seed=0)
    assert set(obs) == {"height_map", "buffer", "lookahead"} and obs in env.observation_space
    assert info["action_mask"].any() and np.array_equal(info["action_mask"], env.action_masks())
    check_env(env)
