#!/usr/bin/env bash
# One GPU device call (< 10 min) of the benchmarks and training this release needs, in time-boxed stages that
# pack their results into $OUT as they go (at most 8 files come back):
#   sim     bench_sim mode d (the full DTRT loop) beside b and c at 4096 episodes -> bench_sim_gpu.json
#   predict bench_predict ($PREDICT_MODELS, default dtrt rt lstm_fc traj_transformer) -> bench_predict_gpu.json;
#           RT's released PyTorch code on the same GPU (.anchor/rt_bench_torch.py, copied from ../shared/anchors)
#           -> rt_bench_torch_gpu.json
#   care    bench_care: 1e5 systems, n = 6 and 12, float32, forward, the solver variants $CARE_VARIANTS
#           -> bench_care_gpu.json
#   controller  bench_controller at 4096 episodes x 200 ticks (the controllers without physics) -> bench_controller_gpu.json
#   sweep   the kappa/alpha sweep with DTRT, 1024 scenes x 15 settings (MJX), once per $SWEEP_RUNS entry (cold
#           or warm compilation cache, XLA autotuning on or off), walls and chunk times -> sweep_gpu_cache.json, misc.tgz
#   diffalpha  experiments/differentiable_alpha.py (check, tune, evaluate; float32 matmuls at full precision)
#           from an empty results/diffalpha (the committed one is another loop's) -> diffalpha.tgz
#   grad    dW/dalpha through the loop on 256 scenes x 10 s (one call, compile and run timed), once per $GRAD_RUNS
#           entry (forward or reverse mode, autotuning on or off) -> grad_gpu_<mode>_<flags>.json
#   table1  RT and the Trajectory Transformer (10 Hz protocol) for the time left -> rt_runs.tgz and one
#           traj_transformer_seed<k>.tgz per Transformer run (the logs and the partial table in misc.tgz)
# Carry .whl (experiments/device_wheels.sh tyro==1.0.17 rich==15.0.0 ...) and .anchor.
#   STAGES="sim predict care sweep grad" LIMIT_S=570 bash experiments/gpu_session.sh
#   MAX_care=90 MAX_predict=150 ...: cap a stage (care, predict, controller; grad and sweep: each run) at that
#   many seconds
set -uo pipefail
T0=$(date +%s)
WHEELS=${WHEELS:-.whl} source experiments/gpu_env.sh
LIMIT=${LIMIT_S:-570}
left() { echo $(( LIMIT - ($(date +%s) - T0) )); }
# a stage's time box: the time left less 20 s, at most $MAX_<stage> seconds when that is set
cap() { local c l; c=$(eval echo "\${MAX_$1:-99999}"); l=$(( $(left) - 20 )); echo $(( c < l ? c : l )); }
MISC=/tmp/misc; mkdir -p "$MISC"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$MISC/gpu.txt"
pack() { tar czf "$OUT/misc.tgz" -C /tmp misc; }
for stage in ${STAGES:-sim predict care sweep grad}; do
  L=$(left); [ "$L" -lt 60 ] && { echo "== $stage skipped: ${L}s left"; continue; }
  echo "== $stage (${L}s left)"
  case $stage in
    sim)
      S=${SIM_S:-240}; [ "$S" -gt $(( L - 20 )) ] && S=$(( L - 20 ))
      timeout "$S" python3 experiments/bench_sim.py --sizes 4096 --modes ${SIM_MODES:-d b c} --deadline-s $(( S - 20 )) \
        --out "$OUT/bench_sim_gpu.json" 2>&1 | grep -v "import warp" | tee "$MISC/bench_sim.log" | tail -8 ;;
    predict)
      timeout $(cap predict) python3 experiments/bench_predict.py --models ${PREDICT_MODELS:-dtrt rt lstm_fc traj_transformer} \
        --calls 500 --train-steps 100 --results /tmp/bp --hlo-dir /tmp/misc/hlo 2>&1 | tee "$MISC/bench_predict.log" | tail -14
      cp /tmp/bp/*.json "$OUT/bench_predict_gpu.json"
      [ "${RT_ANCHOR:-1}" = 1 ] && [ -f .anchor/rt_bench_torch.py ] && RT_DEVICE=cuda timeout $(( $(left) - 20 )) python3 .anchor/rt_bench_torch.py \
        "$OUT/rt_bench_torch_gpu.json" 2>&1 | tee "$MISC/rt_bench_torch.log" | tail -4 ;;
    care)
      timeout $(cap care) python3 experiments/bench_care.py --batches 100000 --n ${CARE_N:-6 12} --dtypes float32 --modes fwd \
        --grid-variants ${CARE_VARIANTS:-lu lu:e gauss:e} --headline-variants --profile --max-seconds $(( L - 40 )) \
        --out "$OUT/bench_care_gpu.json" 2>&1 | tee "$MISC/bench_care.log" | tail -14 ;;
    controller)
      timeout $(cap controller) python3 experiments/bench_controller.py --n 4096 --ticks 200 \
        --out "$OUT/bench_controller_gpu.json" 2>&1 | tee "$MISC/bench_controller.log" | tail -8 ;;
    sweep)
      # $SWEEP_RUNS, each "<name>:<cache>:<flags>": a fresh --out per run; the cache folder names which runs
      # share compiled programs (a run after another of the same cache finds them: warm); flags "at0" add
      # --xla_gpu_autotune_level=0 (XLA picks GEMM kernels without timing candidates). Walls -> sweep_walls.txt
      for spec in ${SWEEP_RUNS:-cold:c1:- warm:c1:-}; do
        IFS=: read -r name cache flags <<< "$spec"
        L=$(left); [ "$L" -lt 90 ] && { echo "== sweep $name skipped: ${L}s left"; continue; }
        xla="${XLA_FLAGS:-}"; [ "$flags" = at0 ] && xla="$xla --xla_gpu_autotune_level=0"
        t0=$(date +%s.%N)
        XLA_FLAGS="$xla" DTRT_JAX_CACHE="/tmp/cache_$cache" timeout $(cap sweep) python3 experiments/sweep_kappa_alpha.py \
          --n 1024 --chunk ${SWEEP_CHUNK:-1024} --backend mjx --out "$MISC/sweep_$name" --deadline-s $(( L - 70 )) 2>&1 \
          | grep -v "import warp\|import mujoco_warp" | tee "$MISC/sweep_$name.log" | sed -n 1,5p
        echo "$name cache=$cache flags=$flags wall_s=$(python3 -c "import time; print(round(time.time() - $t0, 1))")" \
          | tee -a "$MISC/sweep_walls.txt"
        rm -rf "$MISC/sweep_$name/sweep_chunks"  # the per-episode chunks stay on the device; the tables come back
      done
      python3 experiments/sweep_walls.py --misc "$MISC" --out "$OUT/sweep_gpu_cache.json" ;;
    diffalpha)
      rm -rf results/diffalpha
      JAX_DEFAULT_MATMUL_PRECISION=highest timeout $(( L - 20 )) python3 experiments/differentiable_alpha.py \
        --deadline-s $(( L - 60 )) 2>&1 | tee "$MISC/diffalpha.log" | tail -12
      tar czf "$OUT/diffalpha.tgz" results/diffalpha results/differentiable_alpha.* 2>/dev/null ;;
    grad)
      # $GRAD_RUNS, each "<mode>:<flags>" (mode forward|reverse; flags "at0" as for the sweep), 256 scenes x 10 s
      for spec in ${GRAD_RUNS:-forward:- reverse:at0}; do
        IFS=: read -r mode flags <<< "$spec"
        L=$(left); [ "$L" -lt 90 ] && { echo "== grad $mode skipped: ${L}s left"; continue; }
        xla="${XLA_FLAGS:-}"; [ "$flags" = at0 ] && xla="$xla --xla_gpu_autotune_level=0"
        t0=$(date +%s.%N)
        XLA_FLAGS="$xla" DTRT_JAX_CACHE="/tmp/cache_grad_$mode" timeout $(cap grad) python3 -m experiments.grad_timing \
          --n 256 --mode "$mode" --out "$OUT/grad_gpu_${mode}_${flags}.json" 2>&1 | grep -v "import warp\|import mujoco_warp" \
          | tee "$MISC/grad_$mode.log" | tail -12
        echo "grad $mode flags=$flags wall_s=$(python3 -c "import time; print(round(time.time() - $t0, 1))")" \
          | tee -a "$MISC/grad_walls.txt"
      done ;;
    table1)
      python3 experiments/table1_traj100k.py --models rt traj_transformer --seeds 0 1 2 --out runs/table1 \
        --results "$MISC/table1" --time-limit-min "$(python3 -c "print(($(left) - 45) / 60)")" 2>&1 \
        | tee "$MISC/table1.log" | tail -30
      tar czf "$OUT/rt_runs.tgz" runs/table1/10hz/rt 2>/dev/null  # small: with the optimiser state
      for d in runs/table1/10hz/traj_transformer/seed*; do  # large: state only where the file stays < 16 MB
        [ -f "$d/meta.json" ] || continue
        f="$OUT/traj_transformer_$(basename "$d").tgz"
        tar czf "$f" "$d"; [ "$(stat -c %s "$f")" -lt 16000000 ] || tar czf "$f" --exclude='state_*' "$d"
      done ;;
  esac
  pack
done
ls -la "$OUT"; echo "total $(( $(date +%s) - T0 )) s"
