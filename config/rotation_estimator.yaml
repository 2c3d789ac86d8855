# Parameters of the rotation_estimator node (cm_bnb_ros); every one is described by
# `ros2 param describe /rotation_estimator <name>` and in cm_bnb_ros/node/params.py.
# Use: rotation_estimator --ros-args --params-file config/rotation_estimator.yaml
rotation_estimator:
  ros__parameters:
    # input
    input_type: event_packet          # event_packet (event_camera_msgs/EventPacket) | dvs (dvs_msgs/EventArray)
    events_topic: /event_camera/events
    camera_info_topic: ""             # empty: the intrinsics below
    camera_info_timeout_s: 10.0
    # calibration (when camera_info_topic is empty): pixels, plumb_bob k1 k2 p1 p2 k3
    fx: 199.092366542
    fy: 198.82882047
    cx: 132.192071378
    cy: 110.712660011
    width: 240
    height: 180
    distortion: [-0.368436311798, 0.150947243557, -0.000296130534385, -0.000759431726241, 0.0]
    # windows
    window_s: 0.01                    # seconds
    max_events: 20000                 # 0: no cap
    seed: 0
    # solver
    method: bnb                       # bnb | bnb-continuous | gd | rw
    r_max: 10.0                       # rad/s
    tol: 0.001
    rel_tol: 0.0
    time_limit_s: 1.0                 # per window
    max_iterations: 1000000           # BnB boxes per window at most
    multistart: true                  # BnB grid-started ascents (false: faster)
    t_ref: start                      # start | middle (middle: a much faster BnB)
    # solver processes: pool_size * numba_threads <= cores
    pool_size: 1
    numba_threads: 1
    max_in_flight: 4
    drop_policy: drop_oldest          # drop_oldest | block
    # output
    frame_id: ""                      # empty: the events' frame_id
    publish_image: false
    twist_topic: ~/angular_velocity
    image_topic: ~/image
    diagnostics_topic: /diagnostics
    diagnostics_period_s: 1.0
    shutdown_timeout_s: 10.0
