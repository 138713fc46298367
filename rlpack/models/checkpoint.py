"""Save and load a PackingNet with its configs, atomically, with clear errors.

A checkpoint is one ``torch.save`` file holding a dict::

    format      "rlpack.checkpoint"
    version     1
    network     {"net_config": NetConfig dict, "env_shape": EnvShape dict,
                 "state_dict": the net's state_dict}
    ...         any extra entries the caller passes (optimizer, counters, ...)

so a training recipe can put its optimizer, schedule and counters in the same file
and every such file still loads with :func:`load_network` (the evaluation recipe's
``--policy network --checkpoint PATH``). Files are written to a temporary file in
the target folder, flushed, fsynced and moved into place with ``os.replace``: a
crash never leaves a half-written checkpoint under the final name. Loading uses
``torch.load(weights_only=True)`` by default, so extras must be tensors, numbers,
strings and containers of them (e.g. RNG states as tensors).

Examples:
    >>> import tempfile, os
    >>> from rlpack.models import EnvShape, PackingNet
    >>> net = PackingNet(EnvShape((4, 4, 4)), "tiny")
    >>> path = os.path.join(tempfile.mkdtemp(), "net.pt")
    >>> _ = save_checkpoint(path, net, step=3)
    >>> load_network(path).shape.bin_size, load_checkpoint(path)["step"]
    ((4, 4, 4), 3)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import torch

from rlpack.atomic import torch_save

from .cnn import EnvShape, NetConfig, PackingNet

FORMAT = "rlpack.checkpoint"
VERSION = 1


#: what a value file's network estimates (its ``value_target`` entry; written by
#: ``recipes/fit_value.py``, :mod:`rlpack.algorithms.value_fit`)
VALUE_TARGET = "final_utilization"


class CheckpointError(ValueError):
    """A checkpoint file exists but is corrupt, truncated or not an rlpack checkpoint."""


def network_payload(net: PackingNet, weights_dtype: torch.dtype | None = None) -> dict:
    """The ``network`` entry: configs as plain dicts and the state_dict (on CPU).

    A :meth:`~PackingNet.policy_only` network is stored as such (``"policy_only": True``,
    no value weights) and loads back policy only.

    Args:
        net: the network.
        weights_dtype: store floating-point weights in this dtype (e.g. ``torch.bfloat16``:
            half the bytes; they load into a float32 network). None: as they are.

    Examples:
        >>> from rlpack.models import EnvShape, PackingNet
        >>> sorted(network_payload(PackingNet(EnvShape((4, 4, 4)), "tiny")))
        ['env_shape', 'net_config', 'state_dict']
        >>> network_payload(PackingNet(EnvShape((4, 4, 4)), "tiny").policy_only())["policy_only"]
        True
    """
    policy_only = net.value_missing == "policy-only"
    if net.value_head is None and not policy_only:
        raise CheckpointError(f"this network was moved from {net.value_missing} to {net.shape.bin_size} "
                              f"for its policy only (its linear value head stayed behind); save "
                              f"the original network, or this one's policy_only()")
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    if weights_dtype is not None:
        state = {k: v.to(weights_dtype) if v.is_floating_point() else v for k, v in state.items()}
    return {
        "net_config": net.config.to_dict(),
        "env_shape": net.shape.to_dict(),
        "state_dict": state,
        **({"policy_only": True} if policy_only else {}),
    }


def network_from_payload(payload: dict, device: str | torch.device = "cpu") -> PackingNet:
    """Rebuild the network of a :func:`network_payload` dict, in eval mode on ``device``
    (float32 weights, whatever dtype they were stored in).

    Raises:
        CheckpointError: when entries are missing or do not fit the configs.
    """
    try:
        net = PackingNet(EnvShape(**payload["env_shape"]), NetConfig(**payload["net_config"]))
        if payload.get("policy_only"):
            net = net.policy_only()
        net.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"network entry does not describe a PackingNet: {err}") from err
    return net.to(device).eval()


def compact_network(data: dict, weights_dtype: torch.dtype | None = torch.bfloat16,
                    policy_only: bool = False) -> dict:
    """A checkpoint dict (:func:`load_checkpoint`) with its network stored again, its
    weights in ``weights_dtype`` and, with ``policy_only``, without its value part
    (:meth:`PackingNet.policy_only`); other entries are kept.

    Examples:
        >>> from rlpack.models import EnvShape, PackingNet
        >>> data = {"network": network_payload(PackingNet(EnvShape((4, 4, 4)), "tiny")), "step": 3}
        >>> small = compact_network(data, policy_only=True)
        >>> small["step"], small["network"]["policy_only"], small["network"]["state_dict"]["policy_head.bias"].dtype
        (3, True, torch.bfloat16)
    """
    net = network_from_payload(data["network"])
    return {**data, "network": network_payload(net.policy_only() if policy_only else net, weights_dtype)}


def save_checkpoint(path: str | os.PathLike, net: PackingNet, **extra: Any) -> Path:
    """Write ``net`` (configs + weights) and ``extra`` entries to ``path`` atomically.

    Args:
        path: target file; its folder is created if needed.
        net: the network.
        **extra: more entries (e.g. ``optimizer=opt.state_dict()``, ``step=1000``);
            the names ``format``, ``version`` and ``network`` are reserved.

    Returns:
        The path written.

    Examples:
        >>> import tempfile, os
        >>> from rlpack.models import EnvShape, PackingNet
        >>> p = save_checkpoint(os.path.join(tempfile.mkdtemp(), "a", "net.pt"),
        ...                     PackingNet(EnvShape((4, 4, 4)), "tiny"))
        >>> p.exists()
        True
    """
    reserved = {"format", "version", "network"} & set(extra)
    if reserved:
        raise ValueError(f"checkpoint extra entries may not be named {sorted(reserved)}")
    path = Path(path)
    torch_save({"format": FORMAT, "version": VERSION, "network": network_payload(net), **extra}, path)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu",
                    weights_only: bool = True) -> dict:
    """Read and validate a checkpoint dict (the ``network`` entry stays a payload).

    Args:
        path: a file written by :func:`save_checkpoint`.
        map_location: where tensors are loaded.
        weights_only: ``torch.load``'s safe mode; False only for trusted files with
            arbitrary pickled extras.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is corrupt, truncated or not an rlpack checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        if weights_only:  # also reads a training checkpoint (its replay trees), to name it below
            from rlpack.training.checkpoint import safe_load

            data = safe_load(path, map_location)
        else:
            data = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # torch raises many types for bad files
        raise CheckpointError(f"cannot read checkpoint {str(path)!r} (corrupt or truncated?): "
                              f"{type(err).__name__}: {err}") from err
    if isinstance(data, dict) and data.get("format") != FORMAT and {"algo", "iteration"} <= set(data):
        raise CheckpointError(
            f"{str(path)!r} is a training checkpoint (recipes/train.py, algorithm "
            f"{data.get('algorithm')!r}, iteration {data.get('iteration')}), not a network file: give "
            f"the run's network.pt or network_best.pt ({str(path.parent / 'network.pt')!r})")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not an rlpack checkpoint (no format={FORMAT!r})")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{str(path)!r} has checkpoint version {data.get('version')!r}; "
                              f"this code reads version {VERSION}")
    if not isinstance(data.get("network"), dict):
        raise CheckpointError(f"{str(path)!r} has no network entry")
    return data


def check_network_fits(shape: EnvShape, env: Any, path: str | os.PathLike | None = None) -> None:
    """Refuse a network made for another buffer size, rotation count or lookahead than ``env``.

    (Another bin size is no error: :func:`load_network` moves the policy to it.)

    Raises:
        ValueError: naming every differing setting, the network's value and the env's.

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> check_network_fits(EnvShape((10, 10, 10), buffer_size=3), PackingEnv(buffer_size=1))
        Traceback (most recent call last):
        ...
        ValueError: the network is for buffer_size=3, the env has buffer_size=1
    """
    have = EnvShape.from_env(env)
    differ = [name for name in ("buffer_size", "rotations", "lookahead")
              if getattr(shape, name) != getattr(have, name)]
    if differ:
        what = f"checkpoint {str(path)!r}" if path is not None else "the network"
        raise ValueError(f"{what} is for " + ", ".join(f"{n}={getattr(shape, n)}" for n in differ)
                         + ", the env has " + ", ".join(f"{n}={getattr(have, n)}" for n in differ))


def load_network(path: str | os.PathLike, device: str | torch.device = "cpu",
                 weights_only: bool = True, bin_size: Sequence[int] | None = None) -> PackingNet:
    """The network stored in a checkpoint, in eval mode on ``device``, float32, in the
    device's fast conv layout (channels-last on a CPU: :meth:`PackingNet.set_precision`).

    Args:
        path: a file written by :func:`save_checkpoint`.
        device: where the network goes.
        weights_only: see :func:`load_checkpoint`.
        bin_size: act on this ``(W, L, H)`` instead of the training bin
            (:meth:`PackingNet.at_bin_size`: the policy always moves; a linear value
            head does not, and the moved network's ``state_value`` then raises
            :class:`~rlpack.models.cnn.ValueHeadBoundError`). None: the training bin.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is corrupt or its network entry does not fit.
    """
    data = load_checkpoint(path, "cpu", weights_only)
    try:
        net = network_from_payload(data["network"], device)
    except CheckpointError as err:
        raise CheckpointError(f"{str(path)!r}: {err}") from err
    if bin_size is not None and tuple(int(s) for s in bin_size) != net.shape.bin_size:
        net = net.at_bin_size(bin_size)
    return net.set_precision(None)


def load_value_network(path: str | os.PathLike, device: str | torch.device = "cpu",
                       bin_size: Sequence[int] | None = None) -> PackingNet:
    """The network of a value file: one whose value estimates :data:`VALUE_TARGET` (the
    utilisation the episode ends at), as :func:`load_network` loads it.

    Raises:
        ValueError: the file has no ``value_target`` of :data:`VALUE_TARGET`.
    """
    target = load_checkpoint(path).get("value_target")
    if target != VALUE_TARGET:
        raise ValueError(f"{str(path)!r} is not a value file of {VALUE_TARGET!r} (its value_target "
                         f"is {target!r}); write one with recipes/fit_value.py")
    return load_network(path, device, bin_size=bin_size)
