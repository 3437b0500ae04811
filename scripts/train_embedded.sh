#!/usr/bin/env bash
# Run config/train_embedded.yaml (or $CONFIG) in the background with a log.
#
# One command does everything the config asks: export its episodes (reused when present), dense
# vision pre-training of the tower, the tokenizer, behaviour cloning, any DAgger rounds, and
# PROVENANCE.json (settings, git commit, wall time) beside the model. Extra arguments go to
# aeroact-train: `--set key=value` overrides, `--resume` after an interruption.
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
