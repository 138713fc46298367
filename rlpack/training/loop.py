"""The one training loop every algorithm runs: iterate, log, evaluate, checkpoint, resume.

An :class:`Algorithm` owns its env, networks, optimiser and replay; one call of
``iteration()`` collects data and updates the networks, returning scalar metrics.
:func:`train` adds the rest, identically for every algorithm:

* ``<run_dir>/checkpoint.pt``: the algorithm's whole state (``state_dict()``), the
  RNG states, the iteration counter and the config, written atomically every
  ``checkpoint_every`` iterations and at the end; ``resume=True`` continues from it,
  so a killed run loses at most one checkpoint interval;
* ``<run_dir>/network.pt``: the policy network alone (``export_network(path)``),
  which ``recipes/evaluate.py --policy network --checkpoint PATH`` evaluates; it also
  records ``train_seconds`` and ``iterations`` (this run's time and iterations up to that
  network), so a committed network file says how long it trained without the run's logs;
* logs (CSV always, wandb offline by default) and a held-out evaluation of the
  policy alone every ``eval_every`` iterations;
* ``<run_dir>/network_best.pt``: the network at its best held-out evaluation so far
  (model selection on the run's own held-out sequences, never on a test set); its
  score is kept in the checkpoint, so a resumed run only replaces it when beaten.

Resuming (``resume=True``, ``--resume``): with no ``checkpoint.pt`` in the run folder
the run starts fresh and says so (so a job script may always pass ``--resume``). The
checkpoint is read with ``weights_only=True``; its config must match the current one
except the run-control fields (:data:`MAY_CHANGE_ON_RESUME`), else a ``ValueError``
lists the differing fields; CSV logs are cut back to their length at the checkpoint,
so no row appears twice. Temporary files that a kill during a write left in the run
folder (``.NAME.*.tmp``) are removed at the start.

Examples:
    >>> # an Algorithm subclass implements iteration / state_dict / load_state_dict /
    >>> # evaluate / export_network; then
    >>> # train(MyAlgorithm(cfg), cfg)
"""

from __future__ import annotations

import abc
import json
import pathlib
import re
import sys
import time
from typing import Any

from tqdm import tqdm

from .checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .config import CommonConfig, to_dict
from .logging import RunLogger, csv_sizes, truncate_csv

#: config fields a resumed run may change (how long and where it runs, how it reports);
#: any other difference from the checkpoint's config is an error
MAY_CHANGE_ON_RESUME = frozenset({
    "iterations", "resume", "progress", "wandb", "run_dir", "checkpoint_every", "eval_every",
    "device", "threads", "workers", "ray_address",
    "rl_average",  # alphabpp: which weights are scored and exported; no update changes
    "rl_lr", "rl_lr_step", "rl_lr_gamma",  # alphabpp: the RL stage's step from here on
})
_TEMP_FILE = re.compile(r"^\..+\.[A-Za-z0-9_]+\.tmp$")  # rlpack.atomic's temporary files


class Algorithm(abc.ABC):
    """What :func:`train` needs from an algorithm."""

    name: str = "algorithm"

    @abc.abstractmethod
    def iteration(self, index: int) -> dict[str, float]:
        """Collect data and update once; return scalar metrics (losses, rates, ...)."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue: networks, optimiser, schedule, replay, counters."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""

    @abc.abstractmethod
    def evaluate(self) -> dict[str, float]:
        """Held-out evaluation of the policy alone (greedy, no search, non-oracle)."""

    @abc.abstractmethod
    def export_network(self, path: pathlib.Path, **extra: Any) -> None:
        """Write the policy network as a file ``recipes/evaluate.py`` can load, with the
        ``extra`` entries (:func:`train` passes ``train_seconds`` and ``iterations``)."""

    @property
    def frames(self) -> int:
        """Environment steps collected so far (the x axis of the curves)."""
        return 0

    def checkpoint_due(self) -> bool:
        """True to have :func:`train` checkpoint after this iteration whatever the cadence
        (e.g. after a long one-off stage that a crash must not make it redo)."""
        return False


def train(algo: Algorithm, cfg: CommonConfig) -> dict[str, Any]:
    """Run ``algo`` for ``cfg.iterations`` iterations with logs, evaluation and checkpoints.

    Every ``eval_every`` iterations the held-out score is logged and the best network so
    far is exported as ``network_best.pt``; a new run scores its starting network first
    (logged at its frame count), so a run that never beats where it started selects that.

    Returns:
        The last metrics, plus ``"iteration"``.

    Raises:
        FileExistsError: when ``run_dir`` already holds a checkpoint and ``resume``
            is off (so no finished work is overwritten by accident), or is a file.
        ValueError: the checkpoint cannot be read safely, or was written with another
            algorithm or config (the message lists the fields).
    """
    run_dir = pathlib.Path(cfg.run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"run_dir {run_dir} is a file, not a folder: choose another --run-dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files(run_dir)
    ckpt = run_dir / "checkpoint.pt"
    start, best, seconds = 0, float("-inf"), 0.0  # seconds: time in iterations, this run
    if ckpt.exists():
        if not cfg.resume:
            raise FileExistsError(f"{ckpt} exists: pass --resume to continue that run, "
                                  f"or choose another --run-dir")
        state = load_checkpoint(ckpt, map_location=cfg.device)
        check_resume_config(state, algo.name, to_dict(cfg), ckpt)
        try:
            algo.load_state_dict(state["algo"])
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise ValueError(f"{ckpt} does not fit this {algo.name} run: {type(err).__name__}: "
                             f"{(str(err).splitlines() or [''])[0]}") from err
        set_rng_state(state["rng"])
        start = int(state["iteration"])
        best = float(state.get("best_eval", best))
        seconds = float(state.get("train_seconds", seconds))
        if "csv_sizes" in state:
            truncate_csv(run_dir, state["csv_sizes"])
    elif cfg.resume:
        print(f"--resume: no checkpoint in {run_dir}, starting a new run", file=sys.stderr, flush=True)
    (run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
    logger = RunLogger(run_dir, algo.name, cfg.wandb, to_dict(cfg))

    def export(name: str, done: int) -> None:
        algo.export_network(run_dir / name, train_seconds=round(seconds, 1), iterations=done)

    def checkpoint(done: int) -> None:
        save_checkpoint(ckpt, {"algo": algo.state_dict(), "rng": rng_state(), "iteration": done,
                               "config": to_dict(cfg), "algorithm": algo.name, "best_eval": best,
                               "train_seconds": seconds, "csv_sizes": csv_sizes(run_dir)})
        export("network.pt", done)

    metrics: dict[str, Any] = {}
    if start == 0 and cfg.eval_every:  # the starting network is a candidate too (and the
        # curve's first point): a run that never beats it on held-out data selects it
        scores = {f"eval/{k}": v for k, v in algo.evaluate().items()}
        logger.log(scores, step=algo.frames)
        if "eval/utilization" in scores:
            best = scores["eval/utilization"]
            export("network_best.pt", 0)
    # redirected to a log file, the bar writes a line a minute instead of one per update
    bar = tqdm(range(start, cfg.iterations), initial=start, total=cfg.iterations,
               disable=not cfg.progress, desc=algo.name,
               mininterval=0.1 if sys.stderr.isatty() else 60.0)
    for index in bar:
        t0 = time.perf_counter()
        metrics = dict(algo.iteration(index))
        metrics["time/iteration_s"] = time.perf_counter() - t0
        seconds += metrics["time/iteration_s"]
        done = index + 1
        if cfg.eval_every and done % cfg.eval_every == 0:
            metrics.update({f"eval/{k}": v for k, v in algo.evaluate().items()})
            if metrics.get("eval/utilization", best) > best:
                best = metrics["eval/utilization"]
                export("network_best.pt", done)
        logger.log(metrics, step=algo.frames)
        bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items() if k.startswith(("eval/", "loss"))},
                        refresh=False)
        if (done % max(cfg.checkpoint_every, 1) == 0 or done == cfg.iterations
                or algo.checkpoint_due()):
            checkpoint(done)
    if start >= cfg.iterations and not (run_dir / "network.pt").exists():
        checkpoint(start)
    metrics["iteration"] = max(start, cfg.iterations)
    return metrics


def remove_stale_temp_files(run_dir: pathlib.Path) -> list[pathlib.Path]:
    """Delete the temporary files (``.NAME.XXXX.tmp``) that a kill during an atomic write
    left in ``run_dir``, saying so; returns them."""
    stale = sorted(p for p in run_dir.iterdir() if p.is_file() and _TEMP_FILE.match(p.name))
    for path in stale:
        path.unlink(missing_ok=True)
    if stale:
        print(f"removed {len(stale)} unfinished temporary file(s) of an interrupted write in {run_dir}: "
              f"{[p.name for p in stale]}", file=sys.stderr, flush=True)
    return stale


def check_resume_config(state: dict[str, Any], algorithm: str, config: dict[str, Any],
                        path: pathlib.Path) -> None:
    """Refuse to resume a checkpoint of another algorithm or config.

    Raises:
        ValueError: naming the algorithms, or listing every differing field as
            ``field: checkpoint value -> current value`` (fields in
            :data:`MAY_CHANGE_ON_RESUME` may differ).
    """
    saved_algo = state.get("algorithm")
    if saved_algo is not None and saved_algo != algorithm:
        raise ValueError(f"{path} is a {saved_algo!r} run; this is {algorithm!r}: choose another --run-dir")
    saved = state.get("config") or {}

    def same(a: Any, b: Any) -> bool:
        norm = lambda v: list(v) if isinstance(v, (list, tuple)) else v  # noqa: E731
        return norm(a) == norm(b)

    # fields only one side knows (added or dropped by a code change) cannot be compared
    differ = [f"{k}: {saved[k]!r} -> {config[k]!r}" for k in sorted(set(saved) & set(config))
              if k not in MAY_CHANGE_ON_RESUME and not same(saved[k], config[k])]
    if differ:
        raise ValueError(f"{path} was written with another config; differing fields (checkpoint -> "
                         f"now): {'; '.join(differ)}. Resume with the checkpoint's settings (only "
                         f"{sorted(MAY_CHANGE_ON_RESUME)} may change) or choose another --run-dir")
