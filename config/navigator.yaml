# navigator parameters (defaults). Use: navigator --ros-args --params-file config/navigator.yaml
# With sim_bridge, also set use_sim_time: true (sim_bridge publishes /clock).
navigator:
  ros__parameters:
    # Policy spec for aeroact_ros.policy.load_policy: 'embedded', a model directory, the baselines 'random' / 'action-sampling', or 'expert' (privileged sim planner, tests only; needs odom and expert_* parameters)
    policy: embedded
    # Action space the model's text is parsed in: aerialvln | openfly
    action_space: aerialvln
    # K: keyframes per decision; 0 = the checkpoint's (its PROVENANCE.json), 8 without one
    num_frames: 0
    # Which keyframes a decision sees: uniform (AeroAct: K sampled, first and current kept) | fifo (the last K) | current; '' = the checkpoint's (its PROVENANCE.json), uniform without one
    history: ''
    # Which frames join the history: decisions (AeroAct's keyframe selection: the observation of each decision) | primitives (also the frame after every primitive, the KS ablation); '' = the checkpoint's (its PROVENANCE.json), decisions without one
    keyframes: ''
    # torch threads for inference (0 = torch's default). 1: measured on 2 cores, an embedded decision took p50 44 ms idle, 1.5 s with 2 threads next to two busy processes, 65 ms with 1 thread under the same load (a companion computer is rarely idle)
    num_threads: 1
    # Motion output: twist (TwistStamped on cmd_vel) | mavlink (setpoints to mavlink_url)
    output: twist
    # pymavlink connection string of the vehicle when output=mavlink
    mavlink_url: udpout:127.0.0.1:14550
    # Hz (wall) of the MAVLink setpoint stream; >= 2 for PX4
    mavlink_rate: 20.0
    # none | px4_offboard | ardupilot_guided: ask the vehicle for that mode and arm it, and hold until it is in it ('none', the default: the pilot switches modes)
    mavlink_mode: none
    # s (wall) without a vehicle heartbeat before the link counts as lost (keep it above 1 s: vehicles beat at 1 Hz): motion stops, the plan in flight is dropped and re-decided once the vehicle is back
    mavlink_link_timeout: 3.0
    # Camera topic (sensor_msgs/Image, sensor-data QoS)
    image_topic: camera/image_raw
    # raw | compressed (subscribes to <image_topic>/compressed)
    image_transport: raw
    # nav_msgs/Odometry used for the geofence and the expert; '' = dead reckoning only
    odom_topic: odom
    # Hz of the control timer that publishes motion or the zero-velocity hold
    control_rate: 20.0
    # m/s for forward/left/right primitives
    linear_speed: 2.5
    # m/s for ascend/descend primitives
    vertical_speed: 1.0
    # deg/s for turn primitives
    yaw_rate_deg: 30.0
    # s to wait after a motion ends before the next frame counts as the observation
    settle_time: 0.0
    # If > 0: motion starts this many s after the observed frame's stamp (at once if the decision took longer), so timing does not depend on inference jitter and replays are reproducible
    fixed_decision_latency: 0.0
    # s without a valid frame before holding in WAITING_FOR_CAMERA (also mid-primitive: motion stops and the rest of the plan is re-decided when frames return)
    camera_timeout: 2.0
    # s a frame stamp may differ from the node clock, either way (0 = no check). Further off (sim-time frames on a wall-clock node, a camera on another clock), frames are not used: the node holds and names the fix in /aeroact/state and /diagnostics
    max_clock_skew: 5.0
    # Keyframes are stored with their longer side shrunk to this many pixels (0 = camera resolution): bounds memory, e.g. 500 keyframes of 224x224 = 75 MB instead of 460 MB at 640x480; keep it >= the policy's input size (embedded: 96)
    keyframe_size: 224
    # Images with more pixels (height x width) are rejected before decoding (compressed: from the header)
    max_image_pixels: 16777216
    # s (node clock) a decision may take before it is abandoned (its late result is discarded) and retried
    decision_timeout: 60.0
    # Re-decisions after unparseable output / policy errors / refusals before ABORTED
    max_decision_retries: 3
    # Primitive flown on unparseable output instead of re-deciding ('turn_right' reproduces the paper's benchmark rule); '' = re-decide
    parse_failure_fallback: ''
    # Longer instructions are rejected, never truncated
    max_instruction_chars: 20000
    # Assumed ENU z (m) at episode start when no odometry has arrived
    start_altitude: 0.0
    # Geofence floor, ENU z in m
    min_altitude: 0.0
    # Geofence ceiling, ENU z in m
    max_altitude: 120.0
    # Geofence radius: horizontal m from the episode start
    max_distance: 500.0
    # m odometry may stray beyond the fence during motion before the motion is stopped and the episode aborted
    fence_tolerance: 2.0
    # Clamp on the horizontal speed, m/s (a faster linear_speed is lowered to it)
    max_linear_speed: 5.0
    # Clamp on the vertical speed, m/s (a faster vertical_speed is lowered to it)
    max_vertical_speed: 2.0
    # Clamp on the yaw rate, deg/s (a faster yaw_rate_deg is lowered to it)
    max_yaw_rate_deg: 60.0
    # Most primitives one decision may fly (longer requests are clipped)
    max_primitives: 12
    # Primitive steps after which the episode is force-stopped
    max_episode_steps: 500
    # Answer questions on /aeroact/query about the current view on /aeroact/answer (the model's spatial-perception task), between navigation decisions
    queries_enabled: true
    # s (node clock): questions closer together are refused (rate limit)
    query_min_period: 1.0
    # s: a question is refused when the newest camera frame is older
    query_max_frame_age: 1.0
    # After decisions, publish on /aeroact/progress which part of the instruction is done (the model's trajectory-reasoning task over the keyframes), while flying
    progress_enabled: true
    # s (node clock) between progress reports (0 = after every decision)
    progress_min_period: 0.0
    # Force stop after this many identical primitives in a row (0 = off)
    repeat_stop_identical: 40
    # Force stop after this many turns in a row (0 = off)
    repeat_stop_turns: 30
    # Hz of the periodic /aeroact/state and /diagnostics publication
    state_rate: 2.0
    # Episode split for policy=expert (must match sim_bridge)
    expert_split: val_unseen
    # Episode seed for policy=expert (must match sim_bridge)
    expert_seed: 0
    # Episode index for policy=expert (must match sim_bridge)
    expert_episode_index: 0
