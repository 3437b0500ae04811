# sim_bridge parameters (defaults). Use: sim_bridge --ros-args --params-file config/sim_bridge.yaml
sim_bridge:
  ros__parameters:
    # Episode split: train | val_seen | val_unseen
    split: val_unseen
    # Episode generation seed
    seed: 0
    # Index of the episode in (split, seed); setting it at runtime loads that episode
    episode_index: 0
    # Publish the episode instruction on /aeroact/instruction (latched)
    publish_instruction: true
    # MAVLink vehicle endpoint, e.g. udpin:127.0.0.1:14550 ('' = off, fly cmd_vel)
    mavlink_url: ''
    # The MAVLink vehicle follows setpoints only when armed and in OFFBOARD
    mavlink_require_offboard: false
    # Sim seconds per wall second (the sim runs slower if the CPU cannot keep up)
    real_time_factor: 1.0
    # Sim Hz of integration and /clock
    physics_rate: 20.0
    # Sim Hz of camera/image_raw
    camera_rate: 5.0
    # Sim Hz of odom and /aeroact/sim/path
    odom_rate: 10.0
    # Camera width in pixels
    image_width: 224
    # Camera height in pixels
    image_height: 224
    # Camera horizontal field of view
    hfov_deg: 90.0
    # Collision radius of the UAV, m
    uav_radius: 1.0
    # Sim s after the last velocity command before the UAV holds
    cmd_timeout: 0.5
    # Advance sim time only once a cmd_vel stamped at the current sim time arrived (a navigator with use_sim_time and control_rate = physics_rate answers every /clock tick): the closed loop is then deterministic, whatever the CPU load, and flies exactly what aeroact-eval flies; real_time_factor becomes an upper bound
    lockstep: false
    # Wall s a lockstep tick waits for its cmd_vel before it goes on with the last command (no navigator yet, or a stalled one; counted in the log)
    lockstep_timeout: 2.0
    # Sim s after which the episode ends as a timeout
    max_duration: 900.0
    # m between recorded path points while moving (rest poses are always recorded)
    path_spacing: 5.0
    # Success radius for the episode metrics, m
    success_radius: 20.0
