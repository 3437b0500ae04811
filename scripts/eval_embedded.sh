#!/usr/bin/env bash
# The README's results for the embedded model, in the background: closed loop on both splits
# for the shipped model and each training round, the baselines, and step-wise accuracy with the
# real inputs and with the frames or the instruction taken away.
#
#   scripts/eval_embedded.sh             # log: runs/eval_embedded.log; results under runs/eval/
#   EPISODES=10 scripts/eval_embedded.sh # quicker, noisier
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-runs/eval}
LOG=${LOG:-runs/eval_embedded.log}
EPISODES=${EPISODES:-40}
ROUNDS_DIR=${ROUNDS_DIR:-runs/embedded_s2}   # train.work_dir of config/train_embedded.yaml
BASE=${BASE:-runs/embedded_base}             # train.output_dir of config/train_embedded_base.yaml
mkdir -p "$OUT"
export OMP_NUM_THREADS=1 TOKENIZERS_PARALLELISM=false

run() {  # run NAME ARGS...: one aeroact-eval into $OUT/NAME
  local name=$1
  shift
  echo "== $name: aeroact-eval $*"
  "$PY" -m aeroact_ros.training.evaluate --episodes "$EPISODES" --seed 0 --out "$OUT/$name" "$@"
}

{
  for split in val_unseen val_seen; do
    run "embedded_$split" --policy embedded --split "$split" --workers 2
    run "random_$split" --policy random --split "$split" --workers 2
    run "action-sampling_$split" --policy action-sampling --split "$split" --workers 2
    run "expert_$split" --policy expert --split "$split" --workers 2
    # What each stage and round adds: stage 1 and every round of stage 2 but the shipped one.
    for round in "$ROUNDS_DIR"/round-*; do
      if [ -f "$round/model.safetensors" ] && ! cmp -s "$round/model.safetensors" aeroact_ros/policy/embedded/model.safetensors; then
        run "$(basename "$round")_$split" --policy "$round" --split "$split" --workers 2
      fi
    done
  done
  [ -d "$BASE" ] && run base_val_unseen --policy "$BASE" --split val_unseen --workers 2
  for inputs in "" --deaf --blind; do
    run "stepwise_embedded${inputs}" --policy embedded --split val_unseen --stepwise $inputs
  done
  run spatial_embedded --policy embedded --split val_unseen --spatial-qa
  echo "== done"
} >"$LOG" 2>&1 &
echo "evaluation running in the background (pid $!); log: $LOG"
