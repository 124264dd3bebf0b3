#!/usr/bin/env bash
# One GPU device call (< 10 min): where the batch-1 latency goes. bench_predict --latency-only for MODELS
# (default dtrt rt) under XLA's default flags, with command buffers (CUDA graphs) for graphs of any size, with
# loops captured too (RT's recurrences are while loops), and with command buffers off; each run writes
# $OUT/bench_predict_gpu_<tag>.json (the floor of a trivial call; the model with its weights as arguments and
# compiled in; its time per call when calls are queued; its compiled ops). Carry .whl_train.
#   bash experiments/latency_gpu_run.sh                    # MODELS="dtrt" CALLS=1000 also work
set -uo pipefail
source experiments/gpu_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
run() {  # tag, XLA_FLAGS
  echo "== $1: XLA_FLAGS='$2'"
  XLA_FLAGS="$2" timeout ${RUN_S:-100} python3 experiments/bench_predict.py --models ${MODELS:-dtrt rt} --calls ${CALLS:-500} \
    --latency-only --tag "$1" --results "$OUT" 2>&1 | tail -6
}
run default ""
run graphs_with_loops "--xla_gpu_graph_min_graph_size=1 --xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
run graphs_any_size "--xla_gpu_graph_min_graph_size=1"
run graphs_off "--xla_gpu_enable_command_buffer="
ls -la "$OUT"
