#!/usr/bin/env bash
# One GPU device call (< 10 min): where DTRT's batch-1 latency goes. bench_predict for MODELS (default dtrt)
# under XLA's default flags, with command buffers (CUDA graphs) for graphs of any size, and with command
# buffers off; each run writes $OUT/bench_predict_gpu_<tag>.json (the floor of a trivial call, the model with
# its weights as arguments and compiled in). Carry .whl_train.
#   bash experiments/latency_gpu_run.sh                    # MODELS="dtrt rt" CALLS=1000 also work
set -uo pipefail
source experiments/gpu_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
run() {  # tag, XLA_FLAGS
  echo "== $1: XLA_FLAGS='$2'"
  XLA_FLAGS="$2" timeout 150 python3 experiments/bench_predict.py --models ${MODELS:-dtrt} --calls ${CALLS:-500} \
    --train-steps 50 --tag "$1" --results "$OUT" 2>&1 | tail -5
}
run default ""
run graphs_any_size "--xla_gpu_graph_min_graph_size=1"
run graphs_off "--xla_gpu_enable_command_buffer="
ls -la "$OUT"
