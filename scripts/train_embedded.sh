#!/usr/bin/env bash
# Reproduce the shipped embedded checkpoint (aeroact_ros/policy/embedded/) in the background.
#
# One command does everything: config/train_embedded.yaml names config/train_embedded_base.yaml
# as init_from, so stage 1 (export 800 episodes, tokenizer, behaviour cloning from scratch) runs
# first when runs/embedded_base is missing; then stage 2 exports its own episodes, fine-tunes,
# runs the DAgger rounds, ships the round that flies best on val_seen and writes PROVENANCE.json
# (both stages, every round, the selection, git commit, wall time). Exports are reused when
# present. Extra arguments go to aeroact-train, e.g. `--resume` after an interruption.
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
