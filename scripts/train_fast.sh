#!/usr/bin/env bash
# A short recipe (#12: train in <= 3 h on this 2-core machine), from scratch, in the background with one log.
#
# The shipped recipe (scripts/train_shipped.sh, ~6.6 h) reached its model by way of the expert's
# demonstrations (stages 1-5) before it learnt from the sight teacher. This one goes to the teacher
# at once: one run from scratch on the teacher's flights with everything the shipped prompt says
# (the part's climb and the height gap), the sight head, two DAgger rounds relabelled by the teacher
# (1000 steps at 3e-4 each, as the shipped recipe's), flown with the policy's height cap, and the
# clearance head: val_unseen SR 20 in 1 h 47 min (docs/learner.md, "Capped, the shipped recipe's
# round size"). Uncapped, rounds like these taught the copy the climb-descend loop; a third round,
# at 3e-4 or at 1e-4 for 500 steps, raised the collisions and was not selected. A stage whose
# checkpoint exists is skipped, and an interrupted one resumes from its last checkpoint (the DAgger
# stage from its finished rounds): after an interruption, or in the next session, run it again.
#
#   scripts/train_fast.sh               # log: runs/fast.log; the model: runs/fast/dagger
#   ROUNDS=3 ROUND_STEPS=500 ROUND_LR=1.0e-4 scripts/train_fast.sh   # three gentle rounds instead
#   RUNS=runs/fast_no_am EXTRA="--set data.max_merge=1" scripts/train_fast.sh   # an ablation: both runs get EXTRA
#   TOWER=runs/fast/taught RUNS=runs/fast_no_am EXTRA=...   # paired: the full run's tower and sight head
#   UNTIL=taught RUNS=... scripts/train_fast.sh   # stop before DAgger: runs/.../taught is the model
R_DEFAULT=runs/fast
source "$(dirname "$0")/recipe.sh"
STEPS=${STEPS:-2000} ROUNDS=${ROUNDS:-2} ROUND_STEPS=${ROUND_STEPS:-1000} ROUND_LR=${ROUND_LR:-3.0e-4}
GAP=(--set data.part_odometry=true --set data.takeoff_height=1.5)
read -ra EXTRA <<< "${EXTRA:-}"  # overrides given last, so they win (the ablations' variants)
# TOWER: a finished run's taught dir (on the same export's sights) whose frozen tower and sight head
# this run takes instead of drawing its own (~17 min less): two runs then differ only in EXTRA.
TOWER=${TOWER:-}
[ -z "$TOWER" ] || EXTRA+=(--set vision.tower_from="$TOWER")

run() {
  # 1. From scratch (the export, its sights, the teacher's flights and the tower's dense pre-training
  #    come first, ~23 min here), at the from-scratch learning rate.
  train taught "${TAUGHT[@]}" "${GAP[@]}" --set train.init_from=null --set train.learning_rate=1.0e-3 \
    --set train.max_steps="$STEPS" "${EXTRA[@]}"
  # 2. The sight head on the frozen tower, from the demonstrations' and the teacher's frames (TOWER's: the same).
  if [ -n "$TOWER" ]; then
    head_fit taught sight cp "$TOWER/sight_head.safetensors" "$TOWER/sight_head.json" "$R/taught/"
  else
    head_fit taught sight "$PY" -m aeroact_ros.training.sight_head --policy "$R/taught" \
      --data data/sim_train_v4 data/sim_train_v4-teacher
  fi
  # UNTIL=taught ends here: the imitation model, before DAgger (the cheaper, ~50 min ablation)
  if [ "${UNTIL:-}" = taught ]; then echo "== stopped after the sight head: $R/taught is the model"; return; fi
  # 3. DAgger rounds: each round the model flies 300 training episodes and the teacher relabels its
  #    states; the val_seen selection (40 episodes) ships the best round (round 0: no DAgger).
  #    An interrupted stage resumes its finished rounds (only then: PROVENANCE's "resumed" says so).
  train dagger "${TAUGHT[@]}" "${DAGGER[@]}" "${GAP[@]}" --set train.init_from="$R/taught" \
    --set dagger.rounds="$ROUNDS" --set dagger.steps="$ROUND_STEPS" --set dagger.learning_rate="$ROUND_LR" \
    "${EXTRA[@]}"
  # 4. The clearance head, from the shipped round's flights.
  head_fit dagger clearance clearance dagger
  echo "== finished $(date -u +%FT%TZ): $R/dagger is the model"
}

in_background "the short recipe"
