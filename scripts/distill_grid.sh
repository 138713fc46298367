#!/usr/bin/env bash
# A grid of search-distillation fits on one cell's labels, one fit after another, on one thread.
#
#   bash scripts/distill_grid.sh CELL "W:LR W:LR ..." [RUN_DIR [RECIPE FLAGS ...]]
#
# Each W:LR runs `recipes/distill_search.py --resume --collect-minutes 0 --target action
# --departure-weight W --lr LR --eval-num 1000` on the labels in RUN_DIR/labels (default
# runs/distill_CELL), in its own run folder RUN_DIR/grid/wW_lrLR (the labels linked in): its
# log fit.log, its summary distill.json and its candidate network_best.pt (if one beat the
# start on the held-out sequences), whose record names that folder. Two of these may run side
# by side on the same labels with different settings. Flags after RUN_DIR go to the recipe
# last, so they override (the labels' own --chunk / --simulations, a test's sizes). With
# `--archive DIR` among them, a checkout without RUN_DIR/labels gets them back from the
# committed archive (the first fit restores them) instead of a separate restore run. Run it
# from the repo root.
set -euo pipefail
cell=$1; configs=$2; run=${3:-runs/distill_$cell}; shift $(( $# < 3 ? $# : 3 ))
python=${PYTHON:-.venv/bin/python}
[ -f recipes/distill_search.py ] || { echo "distill_grid: run it from the repo root" >&2; exit 2; }
archive=; previous=
for flag in "$@"; do
  if [ "$previous" = --archive ]; then archive=$flag; fi
  case $flag in --archive=*) archive=${flag#--archive=} ;; esac
  previous=$flag
done
if [ -n "$archive" ]; then
  [ -d "$archive" ] || { echo "distill_grid: no archive at $archive" >&2; exit 2; }
  mkdir -p "$run/labels"
fi
[ -d "$run/labels" ] || { echo "distill_grid: no labels at $run/labels" >&2; exit 2; }
labels=$(cd "$run/labels" && pwd)
for c in $configs; do
  w=${c%%:*}; lr=${c##*:}; fit="$run/grid/w${w}_lr${lr}"
  mkdir -p "$fit"; ln -sfn "$labels" "$fit/labels"
  "$python" recipes/distill_search.py --cell "$cell" --episodes 3000 --resume --collect-minutes 0 \
    --run-dir "$fit" --target action --departure-weight "$w" --lr "$lr" --eval-num 1000 \
    "$@" > "$fit/fit.log" 2>&1 || { echo "distill_grid: ${fit##*/} failed: see $fit/fit.log" >&2; exit 1; }
  "$python" -c "import json, sys; d = json.load(open(sys.argv[1])); \
print(sys.argv[2], d['episodes'], 'episodes, best epoch', d['best_epoch'], 'held-out', \
' '.join(f'{100 * x:.2f}' for x in d['held_out_curve']))" "$fit/distill.json" "${fit##*/}"
done
