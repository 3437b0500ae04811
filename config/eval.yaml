# aeroact-eval defaults. For a trained AeroAct checkpoint, num_frames / history /
# keyframe_selection / blind / deaf / image_size are taken from its PROVENANCE.json so the
# policy flies with the settings it was trained with; CLI flags override split, episodes,
# seed, fallback, label_counts, max_steps, quantize and decoding.
split: val_unseen
episodes: 20
seed: 0
max_steps: 500          # primitive steps per episode (AerialVLN's limit)
image_size: 224         # camera resolution when the policy has no PROVENANCE.json
space: aerialvln
num_frames: 8           # K
history: uniform        # uniform | fifo | current
keyframe_selection: true
fallback: turn_right    # unparseable output: turn_right (paper) | hold (as the node: re-decide, then end the episode)
max_decision_retries: 3 # hold: re-decisions before the episode ends (the node's max_decision_retries)
max_primitives: 12      # cap on primitives one decision may execute
repeat_stop_identical: 40  # AirVLN's rule, as the node applies it: stop after 40 identical primitives ...
repeat_stop_turns: 30      # ... or 30 turns in a row (0 = off)
blind: false
deaf: false
label_counts: ""        # action-sampling: PROVENANCE.json or {label: count}; empty = the embedded model's
quantize: null          # int8: CPU dynamic quantization of a model policy (aeroact-eval --quantize int8)
decoding: null          # a model policy's: constrained | free (null: its default; aeroact-eval --decoding)
env: sim                # sim: our city | airsim: an AirSim server (AerialVLN), episodes from episodes_file
episodes_file: ""       # airsim: an AerialVLN episode JSON
episode_frame: ned      # its coordinates: ned (AerialVLN's files) | enu (aeroact-sim-export's)
scene_id: ""            # airsim: only the episodes of this scene (the one the server has open); "" = all
airsim: 127.0.0.1:41451 # the AirSim RPC server
airsim_vehicle: Drone_1
airsim_camera: front_0
airsim_channel_order: bgr  # uncompressed Scene byte order: bgr | rgb (AirSim builds differ: check a frame)
