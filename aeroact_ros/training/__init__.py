"""Training and evaluation of AeroAct policies.

- `dataset`: multi-task samples (navigation, spatial perception, trajectory reasoning) from
  episodes in the AerialVLN layout, lazily decoded frames, batching;
- `train`: weighted multi-task SFT on the transformers Trainer (`aeroact-train`);
- `evaluate`: closed-loop evaluation in the simulator (`aeroact-eval`);
- `ablations`: the paper's ablations as config overrides, trained and evaluated into one table.
- `pool`: the process pools of the evaluation, the DAgger flights and the export, whose errors
  reach the caller instead of hanging it.
"""
