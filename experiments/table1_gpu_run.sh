#!/usr/bin/env bash
# One GPU device call (< 10 min) of Table I training: generates the default set (seed 0, 12 s on an H100; it equals a
# set generated on another machine only to float32 rounding, so its content fingerprint differs), optionally
# runs the prediction benchmark, trains MODELS x SEEDS into runs/table1 inside the working tree, and packs what
# the device can return (at most 8 files of 16 MiB, two folders deep): one $OUT/<model>_<rate>.tgz per model
# and rate (its seeds' meta, logs and parameters; the optimiser state of the runs a time limit cut) and
# $OUT/misc.tgz (logs, the benchmark JSON). A cut run resumes only next to the data file it started on (a
# later call on the same warm machine, carrying nothing): elsewhere train.train refuses the other fingerprint.
# Carry .whl_train (tyro, rich and their deps).
#   MODELS="rt traj_transformer" SEEDS="0 1" LIMIT_MIN=8 BENCH=1 WINDOW="--window.stride 1" bash experiments/table1_gpu_run.sh
# BENCH=1 first runs bench_predict (BENCH_MODELS, default all four; at most BENCH_S s), with RT's released code
# beside it when .anchor (a copy of ../shared/anchors) is carried too. Only the models of MODELS are packed; a
# model's file over 16 MB is split into one per seed (<model>_<rate>_seed<k>.tgz). Nothing is evaluated
# there (--no-evaluate: an evaluation past the time limit would lose the whole call); evaluate here.
# Afterwards, here: for f in <files_at>/*.tgz; do tar xzf $f; done  (misc.tgz unpacks into misc/), then
#   python experiments/table1_traj100k.py --from-checkpoints runs/table1 [--window.stride 1] --ship checkpoints
set -uo pipefail
T0=$(date +%s)
MODELS=${MODELS:-rt lstm_fc traj_transformer}
source experiments/gpu_env.sh
MISC=/tmp/misc
mkdir -p "$MISC"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$MISC/gpu.txt"
if [ "${BENCH:-0}" = 1 ]; then
  # RT's released PyTorch code in the same run when the anchor folder is carried (.anchor: ../shared/anchors)
  ANCHOR=(); [ -f .anchor/rt_bench_torch.py ] && ANCHOR=(--anchor-python python3 --anchor-script .anchor/rt_bench_torch.py)
  timeout "${BENCH_S:-240}" python3 experiments/bench_predict.py --models ${BENCH_MODELS:-dtrt rt lstm_fc traj_transformer} \
    --calls 500 --train-steps 100 --results "$MISC" "${ANCHOR[@]}" 2>&1 | tee "$MISC/bench_predict.log" | tail -30
  echo "== bench done at $(( $(date +%s) - T0 )) s"
fi
LEFT=$(python3 -c "print(${LIMIT_MIN:-8} * 60 - ($(date +%s) - $T0))")  # seconds; LIMIT_MIN may be fractional
python3 experiments/table1_traj100k.py --models $MODELS --seeds ${SEEDS:-0} \
  --out runs/table1 --results "$MISC/results" --time-limit-min "$(python3 -c "print($LEFT/60)")" ${WINDOW:-} --no-evaluate \
  2>&1 | tee "$MISC/table1.log" | tail -80
# One file per (rate, model) of MODELS (the device returns at most 8): finished runs without their optimiser state,
# unfinished ones with it (so that they resume on the next call or here).
for m in runs/table1/*hz/*; do
  [ -d "$m" ] || continue
  rate=$(basename "$(dirname "$m")"); model=$(basename "$m")
  case " $MODELS " in *" $model "*) ;; *) continue ;; esac  # carried-in only
  ex=$(python3 - "$m" <<'PY'
import json, pathlib, sys
for d in sorted(pathlib.Path(sys.argv[1]).glob("seed*")):
    f = d / "meta.json"
    meta = json.loads(f.read_text()) if f.exists() else {}
    if meta.get("last", {}).get("step") is not None and meta["last"]["step"] == meta.get("total_steps"):
        print(f"--exclude={d}/state_*")
PY
)
  f="$OUT/${model}_${rate}.tgz"
  tar czf "$f" $ex "$m"
  if [ "$(stat -c %s "$f")" -gt 16000000 ]; then  # near the 16 MiB (16,777,216 B) a returned file may have
    rm "$f"
    for d in "$m"/seed*; do tar czf "$OUT/${model}_${rate}_$(basename "$d").tgz" $ex "$d"; done
  fi
done
tar czf "$OUT/misc.tgz" -C /tmp misc
ls -la "$OUT"
# the device returns at most 8 files of 16 MiB (64 MiB in all) and drops the rest without a word: say so here
n=$(ls "$OUT" | wc -l); total=$(du -cb "$OUT"/* | tail -1 | cut -f1)
[ "$n" -le 8 ] || echo "WARNING: $n files in \$OUT, only 8 come back: pack fewer models or seeds per call"
[ "$total" -le 67108864 ] || echo "WARNING: \$OUT holds $total bytes, over the 64 MiB that come back"
for f in "$OUT"/*; do [ "$(stat -c %s "$f")" -le 16777216 ] || echo "WARNING: $f is over 16 MiB and will not come back"; done
echo "total $(( $(date +%s) - T0 )) s"
