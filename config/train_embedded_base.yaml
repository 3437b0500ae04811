# Stage 1 of the shipped embedded model: behaviour cloning from scratch on 800 expert demonstrations.
# (scripts/train_embedded.sh runs it in the background with a log and provenance).
# Sized for ~1 hour on a 2-core CPU (PROVENANCE.json has the measured wall time); the same file
# trains bigger models on GPUs with
# --set model.preset=paper-2b --set train.learning_rate=2e-5 --set train.deepspeed=config/deepspeed_zero3.json
export:                 # simulator episodes in the AerialVLN layout; reused when dir/train.json exists
  dir: data/sim_train_n800
  split: train
  episodes: 800
  seed: 2026            # the data seed recorded in PROVENANCE.json
  image_size: 96        # = the model's frame size, so frames are never resized twice
  workers: 2
data:
  max_merge: 3          # action merging (AM)
  keyframe_selection: true   # keyframes at merged boundaries (KS)
  reweight: true        # label reweighting w(a) (LR)
  history: uniform      # long-horizon uniform sampling
  num_frames: 8         # K
  spatial: true         # SP auxiliary task, lambda_sp
  trajectory: true      # TR auxiliary task, lambda_tr
  lambda_sp: 1.0
  lambda_tr: 0.5
  max_compose: 3        # TR compositions of 2-3 consecutive segments
tokenizer:
  vocab_size: 2048
  min_frequency: 2
model:
  preset: embedded      # ~7M parameters, 96 px frames, 9 visual tokens per frame
train:
  output_dir: runs/embedded_base   # stage 1; config/train_embedded.yaml fine-tunes it into the shipped model
  work_dir: runs/embedded
  learning_rate: 1.0e-3 # from scratch; fine-tuning a pretrained VLM wants 2e-5 (the paper's)
  epochs: 1.0
  max_steps: 2400       # ~1 epoch of 800 episodes: ~1 h on 2 shared cores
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
