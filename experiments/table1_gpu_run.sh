#!/usr/bin/env bash
# One GPU device call (< 10 min) of Table I training: generates the default set (seed 0, ~1 min; identical to
# the local one), optionally runs the prediction benchmark, trains MODELS x SEEDS into runs/table1 inside the
# working tree, and packs what the device can return (at most 8 files of 16 MiB, two folders deep): one
# $OUT/<model>_<rate>.tgz per model and rate (its seeds' meta, logs and parameters; the optimiser state of the
# runs a time limit cut, so that they resume on the next call or here) and $OUT/misc.tgz (logs, the
# benchmark JSON, the partial table). Carry runs/table1 back in to continue.
# Carry .whl_train (tyro, rich and their deps).
#   MODELS="rt traj_transformer" SEEDS="0 1" LIMIT_MIN=8 BENCH=1 WINDOW="--window.stride 1" bash experiments/table1_gpu_run.sh
# Afterwards, here: for f in <files_at>/*.tgz; do tar xzf $f; done  (misc.tgz unpacks into misc/), then
#   python experiments/table1_traj100k.py --from-checkpoints runs/table1 [--window.stride 1] --ship checkpoints
set -uo pipefail
T0=$(date +%s)
source experiments/gpu_env.sh
MISC=/tmp/misc
mkdir -p "$MISC"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$MISC/gpu.txt"
if [ "${BENCH:-0}" = 1 ]; then
  python3 experiments/bench_predict.py --models ${BENCH_MODELS:-dtrt rt} --calls 1000 --results "$MISC" 2>&1 | tail -30
  echo "== bench done at $(( $(date +%s) - T0 )) s"
fi
LEFT=$(python3 -c "print(${LIMIT_MIN:-8} * 60 - ($(date +%s) - $T0))")  # seconds; LIMIT_MIN may be fractional
python3 experiments/table1_traj100k.py --models ${MODELS:-rt lstm_fc traj_transformer} --seeds ${SEEDS:-0} \
  --out runs/table1 --results "$MISC/results" --time-limit-min "$(python3 -c "print($LEFT/60)")" ${WINDOW:-} \
  2>&1 | tee "$MISC/table1.log" | tail -80
# One file per (rate, model) (the device returns at most 8): finished runs without their optimiser state,
# unfinished ones with it (so that they resume on the next call or here).
for m in runs/table1/*hz/*; do
  [ -d "$m" ] || continue
  rate=$(basename "$(dirname "$m")"); model=$(basename "$m")
  ex=$(python3 - "$m" <<'PY'
import json, pathlib, sys
for d in sorted(pathlib.Path(sys.argv[1]).glob("seed*")):
    f = d / "meta.json"
    meta = json.loads(f.read_text()) if f.exists() else {}
    if meta.get("last", {}).get("step") is not None and meta["last"]["step"] == meta.get("total_steps"):
        print(f"--exclude={d}/state_*")
PY
)
  tar czf "$OUT/${model}_${rate}.tgz" $ex "$m"
done
tar czf "$OUT/misc.tgz" -C /tmp misc
ls -la "$OUT"
echo "total $(( $(date +%s) - T0 )) s"
