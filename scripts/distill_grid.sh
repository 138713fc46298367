#!/usr/bin/env bash
# A grid of search-distillation fits on one cell's labels, one fit after another, on one thread.
#
#   bash scripts/distill_grid.sh CELL "W:LR W:LR ..." [RUN_DIR [RECIPE FLAGS ...]]
#
# Each W:LR runs `recipes/distill_search.py --resume --collect-minutes 0 --target action
# --departure-weight W --lr LR --eval-num 1000` on the labels in RUN_DIR/labels (default
# runs/distill_CELL) and keeps its log, summary and candidate (if one beat the start on the
# held-out sequences) as RUN_DIR/grid/wW_lrLR.{log,json,pt}. Two of these may run side by side
# on the same labels (split the list): each fits in its own work folder. Flags after RUN_DIR go
# to the recipe last, so they override (the labels' own --chunk / --simulations, a test's sizes).
set -euo pipefail
cell=$1; configs=$2; run=${3:-runs/distill_$cell}; shift $(( $# < 3 ? $# : 3 ))
python=${PYTHON:-.venv/bin/python}
[ -f recipes/distill_search.py ] || { echo "distill_grid: run it from the repo root" >&2; exit 2; }
[ -d "$run/labels" ] || { echo "distill_grid: no labels at $run/labels" >&2; exit 2; }
work=$(mktemp -d "$run/grid_work.XXXX")
trap 'rm -rf "$work"' EXIT
ln -s "$(cd "$run/labels" && pwd)" "$work/labels"
mkdir -p "$run/grid"
for c in $configs; do
  w=${c%%:*}; lr=${c##*:}; tag=w${w}_lr${lr}
  rm -f "$run/grid/$tag.pt"  # a candidate here is this fit's, or none
  "$python" recipes/distill_search.py --cell "$cell" --episodes 3000 --resume --collect-minutes 0 \
    --run-dir "$work" --target action --departure-weight "$w" --lr "$lr" --eval-num 1000 \
    "$@" > "$run/grid/$tag.log" 2>&1
  cp "$work/distill.json" "$run/grid/$tag.json"
  if [ -f "$work/network_best.pt" ]; then cp "$work/network_best.pt" "$run/grid/$tag.pt"; fi
  "$python" -c "import json, sys; d = json.load(open(sys.argv[1])); \
print(sys.argv[2], d['episodes'], 'episodes, best epoch', d['best_epoch'], 'held-out', \
' '.join(f'{100 * x:.2f}' for x in d['held_out_curve']))" "$run/grid/$tag.json" "$tag"
done
