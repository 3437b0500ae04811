# Experiment (#12), second try: the turn-word task first, alone, then navigation. Fine-tuning with
# the task mixed in (config/train_embedded_turns.yaml) saw ~1 700 turn-word samples in 1200 steps
# and learnt neither the task nor the turn directions; the embedded LM alone learns the task in
# 500 steps of 32 (scripts/learnability.py --task turns: first turn 95 % on val_unseen).
#   .venv/bin/python scripts/learnability.py --task turns --init runs/embedded_v4_1700 \
#       --save runs/embedded_v4_turnwarm --steps 600 --every 300 --mirror
#   CONFIG=config/train_embedded_turns_warm.yaml LOG=runs/train_turns_warm.log scripts/train_embedded.sh
# then scripts/turn_direction_probe.py runs/embedded_turns_warm --episodes 12 --turn-words 40.
export:
  dir: data/sim_train_v4
  split: train
  episodes: 800
  seed: 2028            # the data seed recorded in PROVENANCE.json
  image_size: 96        # = the model's frame size, so frames are never resized twice
  workers: 2
vision:
  frames: 12000         # jittered views of the training episodes, 10 % held out
  steps: 2000           # batch 64: ~6 min on 2 cores
  learning_rate: 1.0e-3
  freeze: true          # the VLM then trains only the projector and the language model
data:
  max_merge: 3          # action merging (AM)
  keyframe_selection: true   # keyframes at merged boundaries (KS)
  reweight: true        # label reweighting w(a) (LR) ...
  normalize_weights: true    # ... scaled so navigation samples average weight 1
  history: uniform      # long-horizon uniform sampling
  num_frames: 8         # K
  prompt_style: short   # "paper": AeroAct's exact navigation prompt
  action_history: 6     # null: the paper's prompt, which never says what the drone has done
  spatial: true         # SP auxiliary task, lambda_sp
  trajectory: true      # TR auxiliary task, lambda_tr
  tr_instruction: true
  lambda_sp: 1.0
  lambda_tr: 0.5
  sp_fraction: 0.25
  tr_fraction: 0.5
  max_compose: 3
  mirror: true          # every navigation sample also mirrored (frames flipped, left <-> right)
  turns: true           # the turn-word task (text only)
  lambda_turns: 2.0
tokenizer:
  vocab_size: 2048
  min_frequency: 2
model:
  preset: embedded      # ~7M parameters, 96 px frames, 9 visual tokens per frame
train:
  output_dir: runs/embedded_turns_warm
  work_dir: runs/embedded_turns_warm_work
  init_from: runs/embedded_v4_turnwarm   # v4 at step 1700, its LM warmed up on the turn-word task
  learning_rate: 5.0e-4
  max_steps: 1200
  batch_size: 8
  grad_accum: 2
  warmup_ratio: 0.03
  weight_decay: 0.01
  max_grad_norm: 1.0
  logging_steps: 20
  save_steps: 200
  save_total_limit: 2
  num_threads: 2
  seed: 0
dagger:
  rounds: 0
