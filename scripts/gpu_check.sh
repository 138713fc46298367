#!/usr/bin/env bash
# The paper's configuration on a CUDA GPU, checked and timed in one run (issue 16).
#
#   bash scripts/gpu_check.sh                 # on a CUDA machine: writes docs/bench/gpu.json
#   bash scripts/gpu_check.sh --device cpu    # dry run here: every step, tiny sizes, temp folder
#   GPU_CHECK_DEVICE=cpu bash scripts/gpu_check.sh   # the same dry run
#
# Steps (each under its own time limit, the total under 8 minutes; a failed or timed-out
# step is reported and the next one still runs):
#   1. tests   the device tests (tests/test_device.py --device DEVICE: env, networks,
#              planner, replay + loss, a tiny AlphaBPP run)
#   2. train   recipes/train.py --algo alphabpp --config recipes/configs/alphabpp_paper.yaml
#              --device DEVICE, a few iterations (fewer envs and simulations), then --resume
#              for one more
#   3. eval    the run's network on the cut1 cell (k=0, b=1), --device DEVICE
#   4. bench   rlpack.bench.env, .mcts, .train with --device DEVICE and again with --device cpu
# then one summary table, and the report: docs/bench/gpu.json on a GPU, $OUT/gpu.json dry.
# Knobs: GPU_CHECK_OUT (work folder), PYTHON (default .venv/bin/python), CPU_THREADS
# (torch threads of the CPU side, default all cores).
set -uo pipefail

DEVICE="${GPU_CHECK_DEVICE:-cuda}"
while [ $# -gt 0 ]; do
  case "$1" in
    --device) DEVICE="$2"; shift 2 ;;
    --device=*) DEVICE="${1#--device=}"; shift ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    *) echo "gpu_check.sh: unknown argument $1 (use --device cuda|cpu)" >&2; exit 2 ;;
  esac
done

cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"

if [ "$DEVICE" = "cpu" ]; then   # dry run: tiny sizes, nothing written into the repo
  OUT="${GPU_CHECK_OUT:-$(mktemp -d /tmp/gpu_check.XXXXXX)}"
  REPORT="$OUT/gpu.json"
  CPU_THREADS="${CPU_THREADS:-1}"
  T_TESTS=300; T_TRAIN=300; T_EVAL=120; T_BENCH_ENV=120; T_BENCH_MCTS=300; T_BENCH_TRAIN=300
  TRAIN_SIZE=(--num-envs 2 --simulations 2 --steps-per-iteration 6 --min-replay 16 --batch-size 16
              --eval-num 2)
  ITERS=2
  EVAL_NUM=2
  BENCH_ENV=(--seconds 0.05)
  BENCH_MCTS=(--batches 1 --simulations 2 --network-decisions 1 --skip-heuristic)
  BENCH_TRAIN=(--quick --widths 8 --simulations 2)
else
  OUT="${GPU_CHECK_OUT:-outputs/gpu_check}"
  REPORT="docs/bench/gpu.json"
  CPU_THREADS="${CPU_THREADS:-$(nproc)}"
  T_TESTS=60; T_TRAIN=140; T_EVAL=30; T_BENCH_ENV=30; T_BENCH_MCTS=90; T_BENCH_TRAIN=110
  TRAIN_SIZE=(--num-envs 32 --simulations 20 --steps-per-iteration 16 --min-replay 64
              --batch-size 64 --eval-num 8)
  ITERS=2
  EVAL_NUM=100
  BENCH_ENV=(--seconds 1)
  BENCH_MCTS=(--quick --network-decisions 1 --skip-heuristic)
  BENCH_TRAIN=(--quick)
fi
mkdir -p "$OUT/bench"
STEPS="$OUT/steps.tsv"
: > "$STEPS"
echo "gpu_check: device $DEVICE, work folder $OUT, report $REPORT"

# run NAME LIMIT_S CMD...: time one step, log it to $OUT/NAME.log, record its status
run() {
  local name="$1" limit="$2"; shift 2
  local start end status rc
  echo "== $name: $*"
  start=$(date +%s%N)
  timeout --kill-after=10 "$limit" "$@" > "$OUT/$name.log" 2>&1
  rc=$?
  end=$(date +%s%N)
  case $rc in
    0) status=ok ;;
    124|137) status=timeout ;;
    *) status="failed($rc)" ;;
  esac
  tail -n 3 "$OUT/$name.log" | sed 's/^/   /'
  printf '%s\t%s\t%s\t%s\n' "$name" "$status" "$(awk "BEGIN { print ($end - $start) / 1e9 }")" "$*" >> "$STEPS"
}

# 0. the device exists (a named error, before any work)
if ! "$PY" -c "import sys; from rlpack.cli import check_device; check_device(sys.argv[1])" "$DEVICE"; then
  exit 2
fi

# 1. the device tests
run tests "$T_TESTS" "$PY" -m pytest tests/test_device.py -q -p no:cacheprovider --device "$DEVICE"

# 2. the paper's configuration: a few iterations, then --resume for one more
RUN="$OUT/run"
rm -rf "$RUN"
TRAIN=("$PY" recipes/train.py --algo alphabpp --config recipes/configs/alphabpp_paper.yaml
       --device "$DEVICE" --run-dir "$RUN" "${TRAIN_SIZE[@]}" --eval-every 0
       --checkpoint-every 1 --wandb disabled --no-progress)
run train "$T_TRAIN" "${TRAIN[@]}" --iterations "$ITERS"
run train_resume "$T_TRAIN" "${TRAIN[@]}" --iterations "$((ITERS + 1))" --resume

# 3. the network on one cell (cut1, k=0, b=1)
run eval "$T_EVAL" "$PY" recipes/evaluate.py --policy network --checkpoint "$RUN/network.pt" \
    --data cut1 --num "$EVAL_NUM" --buffer-size 1 --rotations 0 --device "$DEVICE" \
    --out "$OUT/eval" --render 0 --no-progress

# 4. the benchmarks on the device, then the same commands on this machine's CPU
for side in device cpu; do
  if [ "$side" = device ]; then dev="$DEVICE"; threads=1; else dev=cpu; threads="$CPU_THREADS"; fi
  run "bench_env_$side" "$T_BENCH_ENV" "$PY" -m rlpack.bench.env "${BENCH_ENV[@]}" --device "$dev" \
      --threads "$threads" --out "$OUT/bench/env.$side.json"
  run "bench_mcts_$side" "$T_BENCH_MCTS" "$PY" -m rlpack.bench.mcts "${BENCH_MCTS[@]}" --device "$dev" \
      --threads "$threads" --out "$OUT/bench/mcts.$side.json"
  run "bench_train_$side" "$T_BENCH_TRAIN" "$PY" -m rlpack.bench.train "${BENCH_TRAIN[@]}" \
      --device "$dev" --threads "$threads" --out "$OUT/bench/train.$side.json"
done

# the summary table and the report
echo
"$PY" -m rlpack.bench.gpu --dir "$OUT/bench" --steps "$STEPS" --device "$DEVICE" --out "$REPORT"
if grep -qv $'\tok\t' "$STEPS"; then
  echo "gpu_check: some steps did not pass (logs under $OUT)"
  exit 1
fi
echo "gpu_check: every step passed (logs under $OUT)"
