"""Recipe configuration: dataclasses whose every field is a command-line flag.

A recipe declares its config as a dataclass (defaults visible at the top of the
file), and :func:`parse_config` turns each field into ``--field-name`` (booleans
get ``--flag / --no-flag``; tuples take several values). ``--config FILE.yaml``
(or a run folder's ``config.json``, to go on with ``--resume``) loads values first; flags
given on the command line win.

Examples:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Cfg(CommonConfig):
    ...     simulations: int = 100
    >>> cfg = parse_config(Cfg, ["--simulations", "8", "--bin-size", "4", "4", "4"])
    >>> cfg.simulations, cfg.bin_size
    (8, (4, 4, 4))
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import types
import typing
from dataclasses import dataclass
from typing import Any, Sequence, TypeVar

C = TypeVar("C")


@dataclass
class CommonConfig:
    """What every training recipe shares: environment, network size, run control."""

    # environment
    data: str = "cut1"  # training sequences: generator name (rs|cut1|cut2) or a sequence file
    bin_size: tuple[int, int, int] = (10, 10, 10)
    buffer_size: int = 1
    rotations: int = 0
    lookahead: int = 0
    rules: str = "paper"
    num_envs: int = 16
    # held-out evaluation: the network alone (greedy, no search, non-oracle)
    eval_data: str = "cut1"  # generator name (a seed disjoint from training) or a file
    eval_num: int = 32
    eval_every: int = 10  # iterations; 0 = never
    # network (small CPU preset by default; the paper's is width 128, depth 6)
    net_width: int = 64
    net_depth: int = 4
    # optimisation
    lr: float = 1e-3
    iterations: int = 100
    # data collection (rlpack.algorithms.common.make_collector; docs/distributed.md)
    collector: str = "local"  # local (one Collector) | multi (MultiSyncCollector) | ray (RayCollector)
    workers: int = 1  # processes (multi) or Ray actors (ray); num_envs is split among them
    ray_address: str = ""  # ray: "" starts a local Ray runtime; auto | HOST:PORT | ray://HOST:PORT joins one
    prefetch: bool = False  # ray: collect the next batch while the learner updates (one update of policy lag)
    # run control
    seed: int = 0
    device: str = "cpu"
    run_dir: str = "runs/default"
    checkpoint_every: int = 5  # iterations
    resume: bool = False
    wandb: str = "offline"  # offline | disabled
    progress: bool = True


COLLECTORS = ("local", "multi", "ray")


def collector_problems(cfg: CommonConfig) -> list[str]:
    """What is wrong with ``cfg``'s collector fields (empty when nothing), for ``__post_init__``.

    Examples:
        >>> collector_problems(CommonConfig(collector="ray", workers=3, num_envs=16))
        ['num_envs divisible by workers (got 16 and 3)']
    """
    bad = []
    if cfg.collector not in COLLECTORS:
        bad.append(f"collector in {COLLECTORS} (got {cfg.collector!r})")
    if cfg.workers < 1:
        bad.append(f"workers >= 1 (got {cfg.workers!r})")
    elif cfg.collector == "local" and cfg.workers > 1:
        bad.append(f"collector 'multi' or 'ray' for workers > 1 (got collector 'local' and "
                   f"{cfg.workers} workers)")
    elif cfg.num_envs % cfg.workers:
        bad.append(f"num_envs divisible by workers (got {cfg.num_envs} and {cfg.workers})")
    if cfg.ray_address and cfg.collector != "ray":
        bad.append(f"collector 'ray' for ray_address (got collector {cfg.collector!r})")
    if cfg.prefetch and cfg.collector != "ray":
        bad.append(f"collector 'ray' for prefetch (got collector {cfg.collector!r})")
    return bad


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _without_none(hint: Any) -> Any:
    """``X`` of ``X | None`` (a field whose ``None`` default means "derived"); else ``hint``."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1 else hint


def _add_field(parser: argparse.ArgumentParser, f: dataclasses.Field, hint: Any) -> None:
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
    hint = _without_none(hint)
    origin = typing.get_origin(hint)
    if hint is bool:
        parser.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, default=None,
                            help=f"(default: {default})")
    elif origin is tuple:
        item = typing.get_args(hint)[0]
        parser.add_argument(_flag(f.name), type=item, nargs="+", default=None, help=f"(default: {default})")
    else:
        parser.add_argument(_flag(f.name), type=hint, default=None, help=f"(default: {default})")


def build_parser(cls: type, parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with one flag per field of dataclass ``cls``."""
    parser = parser or argparse.ArgumentParser(description=(cls.__doc__ or "").splitlines()[0])
    parser.add_argument("--config", type=pathlib.Path, default=None,
                        help="YAML file of field values (or a run's config.json)")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        _add_field(parser, f, hints[f.name])
    return parser


def config_from_args(cls: type[C], args: argparse.Namespace) -> C:
    """Build ``cls`` from parsed args: defaults < ``--config`` YAML < explicit flags."""
    values: dict[str, Any] = {}
    if getattr(args, "config", None) is not None:
        text = pathlib.Path(args.config).read_text()
        if str(args.config).endswith(".json"):  # a run's config.json (YAML 1.1 reads 2e-05 as a string)
            loaded = json.loads(text)
        else:
            import yaml  # pyyaml: a dependency of wandb, also listed in ours

            loaded = yaml.safe_load(text) or {}
        if not isinstance(loaded, dict):
            raise ValueError(f"{args.config}: expected a mapping of config fields, got {type(loaded).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(k.replace("-", "_") for k in loaded) - names)
        if unknown:
            raise ValueError(f"{args.config}: unknown config fields {unknown}")
        values.update({k.replace("-", "_"): v for k, v in loaded.items()})
    for f in dataclasses.fields(cls):
        given = getattr(args, f.name, None)
        if given is not None:
            values[f.name] = given
    hints = typing.get_type_hints(cls)
    for name, value in values.items():
        if typing.get_origin(_without_none(hints[name])) is tuple and value is not None:
            values[name] = tuple(value)
    return cls(**values)


def parse_config(cls: type[C], argv: Sequence[str] | None = None) -> C:
    """Parse ``argv`` (default: ``sys.argv[1:]``) into dataclass ``cls``."""
    return config_from_args(cls, build_parser(cls).parse_args(argv))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as a plain dict (for checkpoints and logs)."""
    return dataclasses.asdict(cfg)
