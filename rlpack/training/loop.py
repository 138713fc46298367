"""The one training loop every algorithm runs: iterate, log, evaluate, checkpoint, resume.

An :class:`Algorithm` owns its env, networks, optimiser and replay; one call of
``iteration()`` collects data and updates the networks, returning scalar metrics.
:func:`train` adds the rest, identically for every algorithm:

* ``<run_dir>/checkpoint.pt``: the algorithm's whole state (``state_dict()``), the
  RNG states, the iteration counter and the config, written atomically every
  ``checkpoint_every`` iterations and at the end; ``resume=True`` continues from it,
  so a killed run loses at most one checkpoint interval;
* ``<run_dir>/network.pt``: the policy network alone (``export_network(path)``),
  which ``recipes/evaluate.py --policy network --checkpoint PATH`` evaluates;
* logs (CSV always, wandb offline by default) and a held-out evaluation of the
  policy alone every ``eval_every`` iterations;
* ``<run_dir>/network_best.pt``: the network at its best held-out evaluation so far
  (model selection on the run's own held-out sequences, never on a test set); its
  score is kept in the checkpoint, so a resumed run only replaces it when beaten.

Examples:
    >>> # an Algorithm subclass implements iteration / state_dict / load_state_dict /
    >>> # evaluate / export_network; then
    >>> # train(MyAlgorithm(cfg), cfg)
"""

from __future__ import annotations

import abc
import json
import pathlib
import time
from typing import Any

from tqdm import tqdm

from .checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .config import CommonConfig, to_dict
from .logging import RunLogger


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
    def export_network(self, path: pathlib.Path) -> None:
        """Write the policy network as a file ``recipes/evaluate.py`` can load."""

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

    Returns:
        The last metrics, plus ``"iteration"``.

    Raises:
        FileExistsError: when ``run_dir`` already holds a checkpoint and ``resume``
            is off (so no finished work is overwritten by accident).
    """
    run_dir = pathlib.Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = run_dir / "checkpoint.pt"
    start, best = 0, float("-inf")
    if ckpt.exists():
        if not cfg.resume:
            raise FileExistsError(f"{ckpt} exists: pass --resume to continue that run, "
                                  f"or choose another --run-dir")
        state = load_checkpoint(ckpt, map_location=cfg.device)
        algo.load_state_dict(state["algo"])
        set_rng_state(state["rng"])
        start = int(state["iteration"])
        best = float(state.get("best_eval", best))
    (run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
    logger = RunLogger(run_dir, algo.name, cfg.wandb, to_dict(cfg))

    def checkpoint(done: int) -> None:
        save_checkpoint(ckpt, {"algo": algo.state_dict(), "rng": rng_state(), "iteration": done,
                               "config": to_dict(cfg), "algorithm": algo.name, "best_eval": best})
        algo.export_network(run_dir / "network.pt")

    metrics: dict[str, Any] = {}
    bar = tqdm(range(start, cfg.iterations), initial=start, total=cfg.iterations,
               disable=not cfg.progress, desc=algo.name)
    for index in bar:
        t0 = time.perf_counter()
        metrics = dict(algo.iteration(index))
        metrics["time/iteration_s"] = time.perf_counter() - t0
        done = index + 1
        if cfg.eval_every and done % cfg.eval_every == 0:
            metrics.update({f"eval/{k}": v for k, v in algo.evaluate().items()})
            if metrics.get("eval/utilization", best) > best:
                best = metrics["eval/utilization"]
                algo.export_network(run_dir / "network_best.pt")
        logger.log(metrics, step=algo.frames)
        bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items() if k.startswith(("eval/", "loss"))})
        if (done % max(cfg.checkpoint_every, 1) == 0 or done == cfg.iterations
                or algo.checkpoint_due()):
            checkpoint(done)
    if start >= cfg.iterations and not (run_dir / "network.pt").exists():
        checkpoint(start)
    metrics["iteration"] = max(start, cfg.iterations)
    return metrics
