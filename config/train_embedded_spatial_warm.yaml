# Experiment (#12), fifth step: the frames. The longer turn-word model (runs/embedded_turns_warm2)
# answers the simulator's spatial questions about its current view at chance ("Where is the
# river?" 46 %, the "not in view" prior 48 %), so it cannot know when the river "is in front of
# you". First its projector and LM learn the spatial questions alone (tower frozen), then
# navigation is fine-tuned with half of them kept in the mixture:
#   .venv/bin/python scripts/learnability.py --task spatial --init runs/embedded_turns_warm2 \
#       --save runs/embedded_warm2_spwarm --steps 1000 --every 200 --mirror
#   .venv/bin/python scripts/learnability.py --task spatial --init runs/embedded_warm2_spwarm \
#       --save runs/embedded_warm2_spwarm2 --steps 2000 --every 500 --lr 3e-4 --mirror
#   CONFIG=config/train_embedded_spatial_warm.yaml LOG=runs/train_spatial_warm.log scripts/train_embedded.sh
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
  sp_fraction: 0.5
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
  output_dir: runs/embedded_spatial_warm
  work_dir: runs/embedded_spatial_warm_work
  init_from: runs/embedded_warm2_spwarm2   # the longer turn-word model after 3000 spatial-QA steps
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
