"""Replace a cell's committed network with a confirmed candidate; keep the one it replaces.

A candidate (a continued run's ``network_best.pt``, or a file under
``docs/results/networks/candidates/``) replaces ``docs/results/networks/CELL.pt`` only
after it beat that network on a fresh generated set (never a test file; the rule in
``docs/training.md``). This script does the bookkeeping so that every later score still
pairs the network against the one it started from:

1. the committed ``CELL.pt`` moves to ``docs/results/networks/history/CELL_vN.pt``
   (``N`` the next free number);
2. the candidate is written as ``CELL.pt``; when its config's ``init_network`` names
   ``CELL.pt`` (it was continued from the committed file), it is re-pointed to the
   history file, which holds those weights now;
3. a candidate under ``docs/results/networks/candidates/`` is removed (it is adopted).

A committed network is under 2 MB (issue 13). The paper's 128x6 net is 6 MB in float32:
``--compact-to FILE`` writes it without its value trunk and head (acting, search priors
and rollouts use the policy alone) and in bfloat16, 1.5 MB (``rlpack.models.checkpoint.compact_network``). Score the
file written so, not the float32 run file (the rounded weights are the ones that act),
then adopt it.

It refuses a candidate that does not load, that is for another buffer size or rotation
count than the cell, or that is over the size limit. The network and its search rows
are then stale: re-score them with the commands it prints::

    python recipes/adopt_network.py cut1_k1_b1 docs/results/networks/candidates/cut1_k1_b1.pt
    python recipes/adopt_network.py --compact-to /tmp/cut2_k1_b1.pt runs/RUN/network_best.pt
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import cell_env  # noqa: E402

from rlpack.algorithms.cells import CELLS, NETWORK_DIR, Cell  # noqa: E402
from rlpack.atomic import atomic_open, torch_bytes, torch_save  # noqa: E402
from rlpack.envs import PackingEnv  # noqa: E402
from rlpack.models import load_checkpoint, network_from_payload  # noqa: E402
from rlpack.models.checkpoint import check_network_fits, compact_network  # noqa: E402

# ---------------------------------------------------------------- config
HISTORY_DIR = NETWORK_DIR / "history"
CANDIDATE_DIR = NETWORK_DIR / "candidates"
MAX_BYTES = 2_000_000  # issue 13: each committed network under 2 MB


def next_history_path(cell: Cell, history: pathlib.Path = HISTORY_DIR) -> pathlib.Path:
    """``history/CELL_vN.pt`` with the first ``N >= 1`` not taken."""
    n = 1
    while (history / f"{cell.name}_v{n}.pt").exists():
        n += 1
    return history / f"{cell.name}_v{n}.pt"


def adopt(cell: Cell, candidate: pathlib.Path, network_dir: pathlib.Path = NETWORK_DIR,
          max_bytes: int = MAX_BYTES) -> pathlib.Path:
    """Move ``cell``'s committed network to the history folder and put ``candidate`` in
    its place (see the module docstring). Returns the history file.

    Raises:
        FileNotFoundError: no candidate, or no committed network to replace.
        ValueError: the candidate is the committed file, its network does not fit
            the cell (buffer size, rotations; ``check_network_fits``), or it is
            ``max_bytes`` or more.
    """
    committed = network_dir / cell.network_path.name
    if not candidate.is_file():
        raise FileNotFoundError(f"candidate {str(candidate)!r} does not exist")
    if not committed.is_file():
        raise FileNotFoundError(f"{cell.name} has no committed network at {str(committed)!r}")
    if candidate.resolve() == committed.resolve():
        raise ValueError(f"{str(candidate)!r} is already {cell.name}'s committed network")
    data = load_checkpoint(candidate)
    if (size := len(torch_bytes(data))) >= max_bytes:
        raise ValueError(f"{str(candidate)!r} would be {size / 1e6:.2f} MB, over {max_bytes / 1e6:.1f} MB: "
                         f"write it smaller with --compact-to FILE (policy only, bfloat16), score "
                         f"that file, then adopt it")
    check_network_fits(network_from_payload(data["network"]).shape, PackingEnv(**cell_env(cell)),
                       candidate)
    history = next_history_path(cell, network_dir / HISTORY_DIR.name)
    config = data.get("config") or {}
    start = config.get("init_network")
    if start and pathlib.Path(start).resolve() == committed.resolve():
        # the start's weights move to the history file: keep naming them
        config["init_network"] = str(history)
    with atomic_open(history, "wb") as f:  # the same bytes, so its digest still names it
        f.write(committed.read_bytes())
    torch_save(data, committed)  # only now, atomically: a crash loses neither file
    if candidate.resolve().parent == (network_dir / CANDIDATE_DIR.name).resolve():
        candidate.unlink()
    return history


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("cell", nargs="?", choices=list(CELLS))
    p.add_argument("candidate", type=pathlib.Path, help="the network file to commit in its place")
    p.add_argument("--compact-to", type=pathlib.Path, metavar="FILE",
                   help="only write the candidate to FILE policy only, in bfloat16 (no cell: "
                        "adopt FILE after scoring it)")
    args = p.parse_args(argv)
    if args.compact_to is not None:
        if args.cell is not None:
            p.error("--compact-to writes a file to score; adopt it in a second call")
        try:
            data = compact_network(load_checkpoint(args.candidate), policy_only=True)
        except (FileNotFoundError, ValueError) as err:
            p.error(str(err))
        torch_save(data, args.compact_to)
        print(f"{args.compact_to}: {args.compact_to.stat().st_size / 1e6:.2f} MB, policy only, bfloat16")
        return
    if args.cell is None:
        p.error("name the cell whose network the candidate replaces")
    try:
        history = adopt(CELLS[args.cell], args.candidate)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    print(f"{args.cell}: {history} holds the replaced network; {CELLS[args.cell].network_path} "
          f"is {args.candidate}. Re-score the network and its search rows:\n"
          f"  python recipes/cell_results.py --cells {args.cell} --simulations 100\n"
          f"  python recipes/cell_results.py --cells {args.cell} --simulations 100 "
          f"--root-selection halving\n"
          f"  python recipes/results_table.py --render-only")


if __name__ == "__main__":
    main()
