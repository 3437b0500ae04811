# aeroact-eval defaults. For a trained AeroAct checkpoint, num_frames / history /
# keyframe_selection / blind / deaf / image_size are taken from its PROVENANCE.json so the
# policy flies with the settings it was trained with; CLI flags override split, episodes,
# seed, fallback, label_counts, max_steps and quantize.
split: val_unseen
episodes: 20
seed: 0
max_steps: 500          # primitive steps per episode (AerialVLN's limit)
image_size: 224         # camera resolution when the policy has no PROVENANCE.json
space: aerialvln
num_frames: 8           # K
history: uniform        # uniform | fifo | current
keyframe_selection: true
fallback: turn_right    # unparseable output: turn_right (paper) | hold (re-decide, costs a step)
max_primitives: 12      # cap on primitives one decision may execute
blind: false
deaf: false
label_counts: ""        # action-sampling: PROVENANCE.json or {label: count}; empty = the embedded model's
quantize: null          # int8: CPU dynamic quantization of a model policy (aeroact-eval --quantize int8)
