#!/usr/bin/env bash
# The shipped embedded model's recipe, stage by stage, in the background with one log.
#
# Each stage starts from the one before (train.init_from); a stage whose checkpoint exists is
# skipped, so after an interruption run it again and it goes on from the last finished stage.
# On this 2-core machine the stages took 2 564 + 1 283 + 803 + 1 378 + 1 798 + 899 s (about 2.4 h),
# plus the export (~4 min), its sights (~2 min) and the tower's dense pre-training (~7 min); then
# the sight teacher's flights (~7 min), the two runs taught on them and the head fitted again,
# 1 779 + 1 752 + 626 s; then two DAgger rounds relabelled by the sight teacher, 4 187 s with the
# val_seen selection; then two more with the height gap in the prompt on those rounds' states,
# 1 497 + 2 263 s of training plus the selection; then a third, gentler round on the states the
# model flies (about 7 minutes of flying, 687 s of training, the selection); then the clearance head (7 minutes
# of flying, 735 s of fitting): about 6.6 h in all.
# Every stage writes PROVENANCE.json beside its checkpoint; the last one is what ships:
#   cp runs/shipped/own/* aeroact_ros/policy/embedded/
#
#   scripts/train_shipped.sh            # log: runs/train_shipped.log
#   tail -f runs/train_shipped.log
R_DEFAULT=runs/shipped LOG=${LOG:-runs/train_shipped.log}
source "$(dirname "$0")/recipe.sh"

run() {
  # 1. The history-prompt recipe from scratch, quoting the part of the instruction being flown.
  train parts config/train_embedded.yaml --set data.parts=true --set train.max_steps=1700
  # 2. The "Done." answers weighted 5x, so the pointer moves.
  train done config/train_embedded.yaml --set data.parts=true --set data.done_weight=5 \
    --set train.init_from="$R/parts" --set train.max_steps=1200
  # 3. The LM reads "left" and "right": the turn words alone, then navigation with them and the mirror.
  stage turnwarm "$PY" scripts/learnability.py --task turns --init "$R/done" --save "$R/turnwarm" \
    --steps 600 --every 300 --mirror
  train turns config/train_embedded_turns_warm.yaml --set data.parts=true --set data.done_weight=5 \
    --set train.init_from="$R/turnwarm"
  # 4. Each answer first says what the frame shows of the landmark flown to (the sights of the export).
  [ -f data/sim_train_v4/sights.json ] || "$PY" -m sim_bridge.export --split train --episodes 800 --seed 2028 \
    --out data/sim_train_v4 --sights-only
  train sight config/train_embedded_turns_warm.yaml --set data.parts=true --set data.done_weight=5 \
    --set data.sight=true --set data.transition_weight=3 --set train.init_from="$R/turns" --set train.max_steps=1500
  # 5. The sight head: where the named landmark is in the current frame, from the frozen tower.
  head_fit sight sight "$PY" -m aeroact_ros.training.sight_head --policy "$R/sight" --data data/sim_train_v4
  # 6. Navigation copied from the sight teacher's flights (a rule on the model's own inputs, so its
  #    labels follow from the prompt and the sight; the flights are exported by the first run, to
  #    data/sim_train_v4-teacher), every turn one 15-degree step; then as long again with the climb
  #    since the part began in the prompt; the head fitted again on the demonstrations' and the
  #    flights' frames.
  train taught "${TAUGHT[@]}" --set train.init_from="$R/sight" --set train.max_steps=1200
  train taught2 "${TAUGHT[@]}" --set data.part_odometry=true --set train.init_from="$R/taught" \
    --set train.max_steps=1200
  head_fit taught2 sight "$PY" -m aeroact_ros.training.sight_head --policy "$R/taught2" \
    --data data/sim_train_v4 data/sim_train_v4-teacher
  # 7. Two DAgger rounds: the model flies 300 new training episodes, the sight teacher relabels every
  #    state it visits in the model's own part (dagger.teacher: sight); the round that flies best on
  #    40 val_seen episodes ships (round 1 did). Every round keeps taught2's head (frozen tower).
  train dagger "${TAUGHT[@]}" "${DAGGER[@]}" --set train.init_from="$R/taught2" --set dagger.rounds=2 \
    --set dagger.steps=1200
  # 8. The height gap in the prompt ("4 m to climb", data.takeoff_height): two more DAgger rounds
  #    from stage 7's model, on the states stage 7's rounds flew (their collections, linked in and
  #    reused by the resumed stage; the prompts are rebuilt with the gap, the labels are the teacher's).
  if [ ! -f "$R/height/model.safetensors" ] && [ ! -d "$R/height_work/dagger-1" ]; then
    mkdir -p "$R/height_work" && cp -al "$R/dagger_work/dagger-1" "$R/dagger_work/dagger-2" "$R/height_work/"
  fi
  train height "${TAUGHT[@]}" "${DAGGER[@]}" --set data.takeoff_height=1.5 --set train.init_from="$R/dagger" \
    --set dagger.rounds=2 --set dagger.steps=1000
  # 9. A third round on the model's own states, gentler: stage 8's rounds (checkpoints copied, collections
  #    linked) are resumed as they are, and round 3 flies 300 new training episodes with stage 8's
  #    model, then trains 500 steps at a third of the learning rate; the val_seen selection ships it.
  if [ ! -f "$R/own/model.safetensors" ] && [ ! -d "$R/own_work/round-2" ]; then
    mkdir -p "$R/own_work" && cp -r "$R/height_work"/round-{0,1,2} "$R/own_work/" \
      && cp -al "$R/height_work"/dagger-{1,2} "$R/own_work/"
  fi
  train own "${TAUGHT[@]}" "${DAGGER[@]}" --set data.takeoff_height=1.5 --set train.init_from="$R/dagger" \
    --set dagger.rounds=3 --set dagger.steps=500 --set dagger.learning_rate=1.0e-4
  # 10. The clearance head: the model flies 300 training episodes, and a head on the frozen tower learns from
  #     those poses and 10 000 jittered views how far a forward move can fly (the depth layer's corridor).
  head_fit own clearance clearance own
  echo "== finished $(date -u +%FT%TZ): $R/own is the shipped checkpoint"
}

in_background "the shipped recipe"
