#!/usr/bin/env bash
# Train the named cells one after another, each for at most MINUTES of wall time
# (default 26), in runs/CELL; a cell whose run dir holds a checkpoint is resumed.
#   bash scripts/campaign.sh 26 cut1_k1_b1 cut2_k0_b1     # one queue (one thread)
# Configs: recipes/configs/cells/CELL.yaml (from rlpack/algorithms/cells.py). The
# selected network is runs/CELL/network_best.pt (best held-out score).
set -uo pipefail
cd "$(dirname "$0")/.."
minutes=$1; shift
for cell in "$@"; do
  resume=(); [ -f "runs/$cell/checkpoint.pt" ] && resume=(--resume)
  echo "[campaign] $(date -u +%H:%M:%S) $cell (${minutes} min) ${resume[*]}"
  OMP_NUM_THREADS=1 timeout "${minutes}m" .venv/bin/python recipes/train.py --algo alphabpp \
    --config "recipes/configs/cells/$cell.yaml" --run-dir "runs/$cell" --no-progress \
    --wandb disabled "${resume[@]}" > "runs/$cell.log" 2>&1
  rc=$?  # 124: the time limit ended it (network_best.pt is kept)
  echo "[campaign] $(date -u +%H:%M:%S) $cell ended rc=$rc"
done
