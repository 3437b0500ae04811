# Dense vision pre-training, then the VLM from scratch in one stage (measured; not shipped: it flies
# worse than config/train_embedded.yaml's model on val_seen, see the README).
#   CONFIG=config/train_embedded_vision.yaml LOG=runs/train_embedded_vision.log scripts/train_embedded.sh
# 1. Export 1000 simulator episodes (AerialVLN layout, with spatial QA; stage 2's export).
# 2. Pre-train the SigLIP tower on the renderer's per-pixel ground truth (vision:), then freeze it.
# 3. Train the tokenizer and the VLM from scratch on the multi-task mixture.
# PROVENANCE.json records the export, the tower's held-out patch accuracy, the losses and the wall time.
# The same file trains bigger models on GPUs with --set model.preset=paper-2b --set vision.frames=0
# --set train.learning_rate=2e-5 --set train.deepspeed=config/deepspeed_zero3.json (a pretrained
# SigLIP needs no dense pre-training).
export:
  dir: data/sim_train_s2q
  split: train
  episodes: 1000
  seed: 2027            # the data seed recorded in PROVENANCE.json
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
  reweight: true        # label reweighting w(a) (LR)
  history: uniform      # long-horizon uniform sampling
  num_frames: 8         # K
  spatial: true         # SP auxiliary task, lambda_sp
  trajectory: true      # TR auxiliary task, lambda_tr
  tr_instruction: true  # "which part of this instruction is done?": makes the model read the instruction
  lambda_sp: 1.0
  lambda_tr: 0.5
  max_compose: 3        # TR compositions of 2-3 consecutive segments
tokenizer:
  vocab_size: 2048
  min_frequency: 2
model:
  preset: embedded      # ~7M parameters, 96 px frames, 9 visual tokens per frame
train:
  output_dir: runs/embedded_vision
  work_dir: runs/embedded_v3
  learning_rate: 1.0e-3 # from scratch; fine-tuning a pretrained VLM wants 2e-5 (the paper's)
  max_steps: 3600
  batch_size: 8
  grad_accum: 2
  warmup_ratio: 0.03
  weight_decay: 0.01
  max_grad_norm: 1.0
  logging_steps: 20
  save_steps: 250
  save_total_limit: 2
  num_threads: 2
  seed: 0
dagger:
  rounds: 0             # DAgger rounds made the previous model worse (README, "DAgger"); the code stays
