# The shipped embedded model: `aeroact-train --config config/train_embedded.yaml`
# (scripts/train_embedded.sh runs it in the background with a log; `--resume` continues it).
# One stage from scratch, on the camera-solvable episodes (every stop / pass point stated):
# 1. the SigLIP tower is pre-trained on dense per-patch simulator labels (surface, colour, depth)
#    and then frozen;
# 2. the VLM learns navigation with its own progress in the prompt (the last 6 merged actions
#    and the odometry they add up to), on the short prompt (no constant boilerplate), with the
#    paper's label weights rescaled to average 1 per navigation sample and the auxiliary tasks
#    subsampled, so that navigation carries ~2/3 of the loss weight (printed at start).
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
tokenizer:
  vocab_size: 2048
  min_frequency: 2
model:
  preset: embedded      # ~7M parameters, 96 px frames, 9 visual tokens per frame
train:
  output_dir: runs/embedded_v4
  work_dir: runs/embedded_v4_work
  learning_rate: 1.0e-3 # from scratch; fine-tuning a pretrained VLM wants 2e-5 (the paper's)
  max_steps: 3400        # ~2.1 epochs of the navigation samples; ~1.15 s/step on 2 cores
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
