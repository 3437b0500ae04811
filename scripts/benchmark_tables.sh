#!/usr/bin/env bash
# The README's benchmark tables, re-measured through the shared episode loop (EpisodeController),
# in the background: 100 val_unseen episodes (seed 0) for the expert, the perception oracle, the
# baselines and the v4 model, and 40 val_seen episodes for each trained model of the learner
# table. Models that are not on this machine (git-ignored training outputs) are skipped.
#
#   scripts/benchmark_tables.sh            # log: runs/benchmark_tables.log; results under runs/bench_tables/
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-runs/bench_tables}
export OMP_NUM_THREADS=1 TOKENIZERS_PARALLELISM=false
mkdir -p "$OUT"

run() {  # run NAME ARGS...: one aeroact-eval into $OUT/NAME
  local name=$1
  shift
  echo "== $name: aeroact-eval $*"
  "$PY" -m aeroact_ros.training.evaluate --seed 0 --workers 2 --out "$OUT/$name" "$@"
}

{
  for policy in expert perception-oracle action-sampling random; do
    run "$policy" --policy "$policy" --split val_unseen --episodes 100
  done
  for grid in 12 6; do  # the oracle seeing the frame as a vision tower's patch tokens, half-covered / slivers
    for cover in 0.5 0.1; do
      run "perception-oracle_grid${grid}_cover$cover" --policy perception-oracle --split val_unseen --episodes 100 \
        --oracle-grid $grid --oracle-cover $cover
    done
  done
  [ -d runs/embedded_v4 ] && run v4_3400_val_unseen --policy runs/embedded_v4 --split val_unseen --episodes 100
  run shipped_val_seen --policy embedded --split val_seen --episodes 40
  for model in embedded_v4_1700 embedded_v4 ablation_paper_prompt mirror_1700 embedded_turns embedded_turns_warm; do
    [ -d "runs/$model" ] && run "${model}_val_seen" --policy "runs/$model" --split val_seen --episodes 40
  done
  echo "== done"
} >"${LOG:-runs/benchmark_tables.log}" 2>&1 &
echo "running in the background (pid $!); log: ${LOG:-runs/benchmark_tables.log}"
