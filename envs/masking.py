"""ActionMask: TorchRL's action-masking transform, right after partial resets of batched envs.

TorchRL's ``ActionMask`` copies ``action_mask`` into the action spec's mask after every
step and reset, so ``rand_action`` (and ``env.rollout()`` without a policy) samples only
feasible actions. Two cases go wrong with it here, and this drop-in subclass fixes both:

* after a partial (automatic) reset of a ``SerialEnv`` / ``ParallelEnv``, the rows that
  were not reset come back from the workers' buffers with an old mask; this transform
  keeps those rows' masks from the last step instead;
* a finished row has no feasible action (an all-False mask), on which sampling fails;
  this transform allows every action there (stepping a finished row is a no-op).

Put it on the outermost env, e.g. ``TransformedEnv(SerialEnv(4, make_env), ActionMask())``.
A single :class:`~rlpack.envs.PackingEnv` needs no transform: its own action spec
already carries the mask.

Examples:
    >>> from torchrl.envs import SerialEnv, TransformedEnv
    >>> from rlpack.envs import PackingEnv
    >>> env = TransformedEnv(SerialEnv(2, lambda: PackingEnv(batch_size=1)), ActionMask())
    >>> td = env.rollout(50, break_when_any_done=False)  # resets rows as they finish
    >>> td.shape
    torch.Size([2, 1, 50])
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs.transforms import ActionMask as _TorchRLActionMask

from .packing import spec_mask

__all__ = ["ActionMask"]


class ActionMask(_TorchRLActionMask):
    """TorchRL's ``ActionMask`` with the partial-reset and finished-row fixes above.

    Args:
        action_key: the action entry (default ``"action"``).
        mask_key: the mask entry (default ``"action_mask"``).
    """

    def _update(self, mask) -> None:
        self.action_spec.update_mask(spec_mask(mask).to(self.action_spec.device))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.parent is None:
            raise RuntimeError("ActionMask must run inside an environment (TransformedEnv)")
        self._update(next_tensordict.get(self.in_keys[1]))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = spec_mask(tensordict_reset.get(self.in_keys[1])).to(self.action_spec.device)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        old = self.action_spec.mask  # the rows' masks after the last step
        if reset is not None and old is not None and old.shape == mask.shape:
            reset = reset.to(mask.device).reshape(*mask.shape[:-1], -1).any(-1, keepdim=True)
            mask = mask.where(reset, old)
        self.action_spec.update_mask(mask)
        return tensordict_reset
