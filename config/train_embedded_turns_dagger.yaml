# Experiment (#12), fourth step: DAgger on the longer turn-word model (runs/embedded_turns_warm2,
# val_unseen SR 5.0). That model turns ~165 degrees and flies forward into buildings whatever
# the instruction says: it was only ever shown the expert's states, never its own mistakes.
# Each round it flies 100 training episodes (the expert flies beta**r of the decisions), the
# expert relabels every state it visits, and it fine-tunes on all relabelled states so far
# (mirrored, as the demonstrations) plus as many replayed demonstrations; the round that flies
# best on 20 val_seen episodes is kept. train.max_steps 0: no behaviour cloning first.
#   (runs/embedded_turns_warm2: config/train_embedded_turns_warm.yaml with
#    --set train.init_from=runs/embedded_turns_warm --set train.max_steps=2400 ...; see README)
#   CONFIG=config/train_embedded_turns_dagger.yaml LOG=runs/train_turns_dagger.log scripts/train_embedded.sh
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
  output_dir: runs/embedded_turns_dagger
  work_dir: runs/embedded_turns_dagger_work
  init_from: runs/embedded_turns_warm2   # 3600 steps after the turn-word warm-up
  learning_rate: 5.0e-4
  max_steps: 0          # round 0 = init_from as it is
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
  rounds: 4
  episodes: 100
  steps: 400
  learning_rate: 3.0e-4
  beta: 0.5
  replay: 1.0
  select: val_seen
  select_episodes: 20
