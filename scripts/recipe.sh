# Shared by the recipes (scripts/train_shipped.sh, scripts/train_fast.sh): sourced, not run.
# PY, LOG and RUNS may be set by the caller; R is where the stages' checkpoints go.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PY:-.venv/bin/python}
R=${RUNS:-$R_DEFAULT}
LOG=${LOG:-$R.log}
mkdir -p "$R" "$(dirname "$LOG")"
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2} TOKENIZERS_PARALLELISM=false

stage() {  # stage NAME COMMAND...: run COMMAND unless $R/NAME holds a checkpoint
  local name=$1; shift
  if [ -f "$R/$name/model.safetensors" ]; then echo "== $name: done, skipped"; return; fi
  echo "== $name: $(date -u +%FT%TZ)"; "$@"
}
train() {  # train NAME CONFIG OVERRIDES...: an interrupted stage (its work dir holds a checkpoint or
  # a finished DAgger collection) goes on from there with --resume, so a recipe spans sessions
  local name=$1 config=$2 resume=(); shift 2
  [ -n "$(find "$R/${name}_work" \( -name 'checkpoint-*' -o -name dagger.json \) -print -quit 2>/dev/null)" ] \
    && resume=(--resume)
  stage "$name" "$PY" -m aeroact_ros.training.train --config "$config" "$@" \
    --set train.output_dir="$R/$name" --set train.work_dir="$R/${name}_work" "${resume[@]}"
}
head_fit() {  # head_fit NAME KIND COMMAND...: fit a head (KIND: sight or clearance) beside $R/NAME unless it is there
  local name=$1 kind=$2; shift 2
  if [ -f "$R/$name/${kind}_head.safetensors" ]; then echo "== $name $kind head: done, skipped"; return; fi
  echo "== $name $kind head: $(date -u +%FT%TZ)"; "$@"
}
in_background() {  # in_background WHAT: run the caller's `run` in the background, appending to $LOG
  # appended, so a resumed recipe keeps the lines of the stages it skips
  run >>"$LOG" 2>&1 &
  echo "$1 is running in the background (pid $!); log: $LOG"
}
clearance() {  # clearance NAME: the model flies 300 training episodes; the clearance head learns from them
  local name=$1
  [ -f "$R/${name}_flights/metrics.json" ] || OMP_NUM_THREADS=1 "$PY" -m aeroact_ros.training.evaluate \
    --policy "$R/$name" --split train --episodes 300 --seed 11 --workers 2 --out "$R/${name}_flights"
  "$PY" -m aeroact_ros.training.clearance_head --policy "$R/$name" --flights "$R/${name}_flights" \
    --episodes 400 --views 10000
}

# Navigation learnt from the sight teacher's flights (data/sim_train_v4-teacher, exported by the first
# run that needs them), every turn one 15-degree step; and its DAgger rounds, relabelled by the teacher.
TAUGHT=(config/train_embedded_turns_warm.yaml --set data.parts=true --set data.done_weight=5 --set data.sight=true
        --set data.transition_weight=3 --set data.merge_turns=false --set export.teacher=true)
DAGGER=(--set data.part_odometry=true --set train.max_steps=0 --set dagger.teacher=sight --set dagger.beta=0
        --set dagger.episodes=300 --set dagger.select=val_seen --set dagger.select_episodes=40)
