"""Write a weight soup of network files: one network, the weighted mean of their weights.

Members are network files of one architecture (``rlpack.models.soup.average_networks``),
e.g. a cell's committed network and its siblings (the run that made it, repeated from the
same start with another seed). The soup is written atomically as a checkpoint that
``recipes/evaluate.py --policy network --checkpoint FILE`` loads, with its members' paths
and weights in its ``soup`` entry; score it paired against the committed network before
adopting it (``recipes/adopt_network.py``)::

    python recipes/soup_networks.py docs/results/networks/cut1_k0_b3.pt \\
        runs/cut1_k0_b3_sib42/network_best.pt --out /tmp/soup.pt
    python recipes/evaluate.py --policy network --checkpoint /tmp/soup.pt \\
        --against network --against-checkpoint docs/results/networks/cut1_k0_b3.pt \\
        --data cut1 --rotations 0 --buffer-size 3 --first 0 --num 3000 --seed SEED
"""

from __future__ import annotations

import argparse
import pathlib

from rlpack.models import load_checkpoint, network_from_payload, save_checkpoint
from rlpack.models.soup import average_networks


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("members", nargs="+", type=pathlib.Path, help="two or more network files")
    p.add_argument("--out", type=pathlib.Path, required=True, help="the soup's file")
    p.add_argument("--weights", type=float, nargs="+", default=None,
                   help="one weight a member (default: equal)")
    args = p.parse_args(argv)
    if args.out.resolve() in {m.resolve() for m in args.members}:
        p.error(f"--out {args.out} is one of the members: write the soup to a new file")
    try:
        datas = [load_checkpoint(m) for m in args.members]
        nets = [network_from_payload(d["network"]) for d in datas]
        soup = average_networks(nets, args.weights)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    weights = args.weights or [1.0] * len(nets)
    # the first member's run config stays (what the network reads and was trained on)
    extra = {k: v for k, v in datas[0].items() if k == "config"}
    save_checkpoint(args.out, soup, soup={"members": [str(m) for m in args.members],
                                          "weights": [float(w) for w in weights]}, **extra)
    print(f"{args.out}: the soup of {len(nets)} networks (weights {weights}), "
          f"{args.out.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
