"""Gymnasium wrapper: one packing bin as a ``gymnasium.Env``, registered as ``"rlpack/OnlinePacking-v0"``.

For users of other RL libraries. It wraps the same core as the batched TorchRL
env (a :class:`~rlpack.envs.packing.PackingEnv` with ``batch_size=1`` inside),
so rules, rotations, buffer and item sources behave identically.

Making it by id: importing :mod:`rlpack.envs` registers the id. Gymnasium 1.x has
no plugin entry points any more, so in a fresh interpreter (e.g. a subprocess of a
vectorised env) name the module in the id and gymnasium imports it:
``gymnasium.make("rlpack.envs:rlpack/OnlinePacking-v0")``.

Spaces:
    observation: ``Dict`` of
        ``height_map``  ``Box(0, H, (W, L), int64)``
        ``buffer``      ``Box(0, max(W, L, H), (b, 3), int64)``, zeros = empty slot
        ``lookahead``   ``Box(0, max(W, L, H), (n, 3), int64)``, only when ``lookahead > 0``
        ``action_mask`` ``MultiBinary(b*(k+1)*W*L)`` (int8), 1 = feasible; left out with
                        ``mask_in_observation=False`` (then an MLP / CNN feature extractor
                        does not get the ``b*(k+1)*W*L`` extra inputs)
    action: ``Discrete(b*(k+1)*W*L)``, the flat index ``((slot*(k+1)+o)*W + x)*L + y``.

Reward ``10 * V_item / V_bin``; ``terminated`` when nothing buffered fits or no
items are left; never truncated. ``info`` holds ``packed_items``,
``packed_volume``, ``utilization``, ``invalid_action`` and ``action_mask`` (bool).

Infeasible actions: by default (``invalid_action="terminate"``) an infeasible or
out-of-range action ends the episode with reward 0 and ``info["invalid_action"]
= True``, as unmasked agents (and ``gymnasium.utils.env_checker.check_env``,
which steps with ``action_space.sample()``) expect; pass
``invalid_action="raise"`` to get the core's ``ValueError`` naming the action.

Action masks, for masked agents:
    * ``obs["action_mask"]`` (``env.action_space.sample(mask=obs["action_mask"])``) or
      ``info["action_mask"]``;
    * :meth:`OnlinePackingEnv.action_masks`, the method sb3-contrib's ``MaskablePPO``
      calls. Gymnasium's wrappers do not forward methods: through ``gymnasium.make``
      call ``env.unwrapped.action_masks()`` or ``env.get_wrapper_attr("action_masks")()``
      (what Stable-Baselines3's vectorised envs do for ``MaskablePPO``, e.g. after
      ``make_vec_env("rlpack.envs:rlpack/OnlinePacking-v0", n_envs=4)``);
    * gymnasium's vector API: ``envs.call("action_masks")`` (one array per env) or
      ``infos["action_mask"]`` (stacked, ``[num_envs, A]``).

Seeding: without a seed, episodes take the item source's sequences in order
(sequence 0, 1, ... of the generator with the constructor's ``seed``, or of the
file). ``reset(seed=s)`` starts stream ``s`` and each later ``reset()`` takes its
next sequence: a generator's stream of a seed derived from ``(seed, s)`` (so the
copies a vectorised env seeds ``s, s+1, ...`` never share sequences), or a file in
an order shuffled by ``s``. The same ``s`` always gives the same episodes.
``reset(options={"sequence": i})`` plays sequence ``i`` of the source as given.

Rendering: ``render_mode="rgb_array"`` (what Stable-Baselines3's ``make_vec_env``
passes) makes :meth:`render` return the frame ``PackingEnv.render`` draws; ``None``
(default) draws nothing.

Examples:
    >>> import gymnasium
    >>> import rlpack.envs.gym  # registers the id
    >>> env = gymnasium.make("rlpack/OnlinePacking-v0", buffer_size=3, rotations=1, generator="cut2")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs), obs["action_mask"].shape, bool(env.unwrapped.action_masks().any())
    (['action_mask', 'buffer', 'height_map'], (600,), True)
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from .packing import PackingEnv

ENV_ID = "rlpack/OnlinePacking-v0"


class OnlinePackingEnv(gymnasium.Env):
    """A single online 3D bin packing env with an item buffer, in the gymnasium API.

    Args:
        invalid_action: ``"terminate"`` (default: an infeasible action ends the
            episode, reward 0) or ``"raise"`` (a ``ValueError``).
        render_mode: ``None`` (default) or ``"rgb_array"`` (:meth:`render` returns
            an ``[H, W, 3]`` uint8 frame of the bin).
        mask_in_observation: keep ``action_mask`` in the observation (default True);
            the mask is in ``info`` and :meth:`action_masks` either way.
        **kwargs: any :class:`~rlpack.envs.packing.PackingEnv` argument except
            ``batch_size`` (``bin_size``, ``buffer_size``, ``rotations``,
            ``lookahead``, ``rules``, ``sequences`` / ``generator``, ``seed``, ...).

    Examples:
        >>> env = OnlinePackingEnv(generator="rs", seed=1)
        >>> obs, info = env.reset(seed=3)
        >>> action = env.action_space.sample(mask=obs["action_mask"])
        >>> obs, reward, terminated, truncated, info = env.step(action)
        >>> info["packed_items"], truncated
        (1, False)
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, *, invalid_action: str = "terminate", render_mode: str | None = None,
                 mask_in_observation: bool = True, **kwargs: Any):
        if "batch_size" in kwargs:
            raise ValueError("OnlinePackingEnv is a single env; use rlpack.envs.PackingEnv for batches")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.mask_in_observation = bool(mask_in_observation)
        self.core = PackingEnv(batch_size=1, invalid_action=invalid_action, **kwargs)
        self._source = self.core.source  # the source as given; seeded resets play its streams
        W, L, H = self.core.bin_size
        side = max(W, L, H)
        obs = {
            "height_map": spaces.Box(0, H, (W, L), np.int64),
            "buffer": spaces.Box(0, side, (self.core.buffer_size, 3), np.int64),
        }
        if self.mask_in_observation:
            obs["action_mask"] = spaces.MultiBinary(self.core.num_actions)
        if self.core.lookahead:
            obs["lookahead"] = spaces.Box(0, side, (self.core.lookahead, 3), np.int64)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(self.core.num_actions)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode on the next sequence of the stream (stream ``seed`` when given).

        Args:
            seed: start the stream of this seed (see the module docstring).
            options: ``{"sequence": i}`` plays sequence ``i`` of the item source as given
                (the stream goes on unchanged afterwards).
        """
        super().reset(seed=seed)
        if seed is not None:
            self.core.source = self._source.stream(int(seed))
        options = dict(options or {})
        index = options.pop("sequence", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['sequence']")
        if index is None:
            self._state = self.core.reset()
        else:
            if int(index) < 0:
                raise ValueError(f"options['sequence'] must be >= 0, got {index!r}")
            stream, position = self.core.source, self._source.position
            self.core.source, self._source.position = self._source, int(index)
            try:
                self._state = self.core.reset()
            finally:
                self.core.source, self._source.position = stream, position
        return self._observation(), self._info(invalid=False)

    def step(self, action):
        """Place one buffered item; see the module docstring for the action layout."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        arr = np.asarray(action)
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"action must be one integer, got {action!r}")
        td = self._state.clone()
        td.set("action", torch.tensor([int(arr.reshape(()))], device=self.core.device))
        before = int(td["packed_items"][0])
        live = not bool(td["done"].any())
        nxt = self.core.step(td).get("next")
        self._state = nxt.exclude("reward")
        invalid = live and int(nxt["packed_items"][0]) == before
        reward = float(nxt["reward"][0, 0])
        terminated = bool(nxt["done"][0, 0])
        return self._observation(), reward, terminated, False, self._info(invalid)

    def action_masks(self) -> np.ndarray:
        """The current feasible actions as a bool array (the name sb3-contrib's MaskablePPO calls)."""
        if self._state is None:
            raise RuntimeError("call reset() before action_masks()")
        return self._state["action_mask"][0].cpu().numpy().copy()

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: an ``[H, W, 3]`` uint8 frame of the bin; else None."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        return self.core.render(self._state)

    def _observation(self) -> dict[str, np.ndarray]:
        td = self._state
        obs = {
            "height_map": td["height_map"][0].cpu().numpy().copy(),
            "buffer": td["buffer"][0].cpu().numpy().copy(),
        }
        if self.mask_in_observation:
            obs["action_mask"] = td["action_mask"][0].cpu().numpy().astype(np.int8)
        if self.core.lookahead:
            obs["lookahead"] = td["lookahead"][0].cpu().numpy().copy()
        return obs

    def _info(self, invalid: bool) -> dict[str, Any]:
        td = self._state
        return {
            "packed_items": int(td["packed_items"][0]),
            "packed_volume": int(td["packed_volume"][0]),
            "utilization": float(self.core.utilization(td)[0]),
            "invalid_action": bool(invalid),
            "action_mask": self.action_masks(),
        }


def register_env() -> None:
    """Register :data:`ENV_ID` with gymnasium (does nothing when it is registered already)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="rlpack.envs.gym:OnlinePackingEnv")


register_env()
