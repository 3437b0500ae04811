#!/usr/bin/env bash
# Reproduce the shipped embedded checkpoint (aeroact_ros/policy/embedded/) in the background.
#
# One command does everything: export the simulator's training episodes with the config's fixed
# data seed (reused if data/sim_train/train.json exists), train the tokenizer, train the model,
# save model.safetensors + tokenizer + PROVENANCE.json (config, data seed, git commit, samples,
# loss, wall time). Extra arguments go to aeroact-train, e.g. `--resume` after an interruption.
#
#   scripts/train_embedded.sh            # log: runs/train_embedded.log, pid: runs/train_embedded.pid
#   tail -f runs/train_embedded.log
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
LOG=${LOG:-runs/train_embedded.log}
CONFIG=${CONFIG:-config/train_embedded.yaml}
mkdir -p runs "$(dirname "$LOG")"
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2} TOKENIZERS_PARALLELISM=false
nohup "$PY" -m aeroact_ros.training.train --config "$CONFIG" "$@" >"$LOG" 2>&1 &
echo $! >runs/train_embedded.pid
echo "aeroact-train running in the background (pid $(cat runs/train_embedded.pid)); log: $LOG"
