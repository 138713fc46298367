"""Training infrastructure shared by every algorithm: config, checkpoints, logging, the loop.

An algorithm (AlphaGo adaptation, PPO, A2C, ACKTR) implements the small
:class:`~rlpack.training.loop.Algorithm` interface; :func:`~rlpack.training.loop.train`
runs it with resume, periodic evaluation, checkpoints and logs, so every recipe has
the same behaviour and checkpoint format.
"""

from .checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .config import CommonConfig, config_from_args, parse_config
from .logging import RunLogger, read_metric
from .loop import Algorithm, train

__all__ = [
    "Algorithm",
    "CommonConfig",
    "RunLogger",
    "config_from_args",
    "load_checkpoint",
    "parse_config",
    "read_metric",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "train",
]
