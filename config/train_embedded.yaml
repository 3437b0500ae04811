# The shipped embedded model: `aeroact-train --config config/train_embedded.yaml`
# (scripts/train_embedded.sh runs it in the background with a log).
# Stage 2 of 2. It fine-tunes stage 1 (config/train_embedded_base.yaml: behaviour cloning from
# scratch, trained first when runs/embedded_base is missing) on 1000 new demonstrations, with
# trajectory-reasoning prompts that quote the instruction, then runs DAgger rounds in which the
# model flies and the expert relabels what it sees, and ships the round that flies best on
# val_seen. PROVENANCE.json records both stages, every round, the selection and the wall time.
export:
  dir: data/sim_train_s2q
  split: train
  episodes: 1000
  seed: 2027            # new episodes: stage 1 used seed 2026
  image_size: 96
  workers: 2
data:
  max_merge: 3
  keyframe_selection: true
  reweight: true
  history: uniform
  num_frames: 8
  spatial: true
  trajectory: true
  tr_instruction: true  # "which part of this instruction is done?": makes the model read the instruction
  lambda_sp: 1.0
  lambda_tr: 0.5
  max_compose: 3
model:
  preset: embedded      # unused: the architecture and tokenizer come from init_from
train:
  init_from: config/train_embedded_base.yaml
  output_dir: aeroact_ros/policy/embedded
  work_dir: runs/embedded_s2
  learning_rate: 5.0e-4
  max_steps: 1000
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
  rounds: 2
  episodes: 100         # training episodes the model flies per round (seed 17 + round)
  beta: 0.5             # round r flies the expert's action with probability 0.5 ** r
  max_steps: 200
  steps: 400            # fine-tuning steps per round on relabelled + replayed demonstrations
  learning_rate: 3.0e-4
  replay: 1.0
  workers: 2
  select: val_seen      # ship the round with the best closed loop on 20 val_seen episodes (SR, then nDTW)
  select_episodes: 20
