#!/usr/bin/env bash
# Can a model fit its own training data? Scores MODEL step-wise on the first 8 training episodes of
# CONFIG's export (default config/train_embedded.yaml; SEED, its export seed, regenerates them), fine-tunes it 300 steps
# (about 10 epochs) on only those episodes' navigation samples, and scores it again. A learner that
# stays near the label prior here cannot be fixed by more data or DAgger.
#
#   scripts/fit_test.sh NAME MODEL FREEZE [--set KEY=VALUE ...]   # e.g. scripts/fit_test.sh shipped embedded false
#   (extra arguments go to aeroact-train, e.g. --set data.reweight=false)
#   results: runs/fit8/NAME_before/stepwise.json and runs/fit8/NAME_after/stepwise.json
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: $0 NAME MODEL FREEZE(true|false) [--set KEY=VALUE ...]" >&2; exit 2; }
name=$1 model=$2 freeze=$3
shift 3  # the rest goes to aeroact-train
PY=${PY:-.venv/bin/python}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-80} OMP_NUM_THREADS=2 TOKENIZERS_PARALLELISM=false
out=runs/fit8
config=${CONFIG:-config/train_embedded.yaml} seed=${SEED:-2028}
score() {  # score POLICY DIR
  "$PY" -m aeroact_ros.training.evaluate --policy "$1" --split train --seed "$seed" --episodes 8 --workers 2 \
    --stepwise --out "$2"
}
score "$model" "$out/${name}_before"
"$PY" -m aeroact_ros.training.train --config "$config" --set export.seed="$seed" \
  --set export.dir=data/fit8 --set export.episodes=8 --set vision.frames=0 --set vision.freeze="$freeze" \
  --set train.init_from="$model" --set train.max_steps=300 --set train.learning_rate=5.0e-4 \
  --set train.batch_size=8 --set train.grad_accum=1 --set train.save_steps=1000 \
  --set data.spatial=false --set data.trajectory=false \
  --set train.output_dir="$out/$name" --set train.work_dir="$out/${name}_work" "$@"
score "$out/$name" "$out/${name}_after"
