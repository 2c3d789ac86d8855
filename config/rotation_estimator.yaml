# Parameters of the rotation_estimator node (cm_bnb_ros); every one is described by
# `ros2 param describe /rotation_estimator <name>` and in cm_bnb_ros/node/params.py.
# Use: rotation_estimator --ros-args --params-file config/rotation_estimator.yaml
#
# This is the real-time configuration (the parameters' defaults, plus a DAVIS240C
# calibration in the intrinsics parameters, which have no default), for 2 cores: every 10 ms
# window is solved first by the fast local path (warm-started Newton on the smooth contrast
# of at most 3000 events, a few ms), published within 100 ms of its end; the global search
# (anytime BnB seeded with that estimate) runs in a low-priority worker on what is left,
# where it can end within the first half of the window's deadline, and reports its
# certificate on ~/certificate. A first solve that starts after half the deadline skips
# the covariance to catch up. For certified-only offline use see the README.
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
    max_events: 3000                  # cap per window (uniform random subset); 0: no cap
    seed: 0
    # first solve of every window
    method: gd                        # gd | rw (real-time local path) | bnb-continuous | bnb
    r_max: 10.0                       # rad/s
    max_evaluations: 20               # gd/rw: objective evaluations per window at most
    time_limit_s: 1.0                 # per window (BnB as the first solve; bound of gd/rw)
    t_ref: middle                     # start | middle (warp reference time)
    device: cpu                       # cpu | cuda (the bnb-continuous search on a GPU)
    taylor_radius: 2.0                # bnb-continuous, cpu: second-order bound on boxes moving <= 2 sigma
    pair_radius: 0.0                  # pair-coupled bound (0: off; seconds per box, not for real time)
    pair_tile: 16                     # its tile side, pixels: 4 | 8 | 16 | 32 | 64
    # global search, seeded with the first estimate, as far as capacity allows
    global_method: bnb-continuous     # bnb-continuous | bnb | none
    global_time_limit_s: 0.03         # per search
    global_workers: -1                # low-priority worker processes; -1: auto, the cores the
                                      # first solves leave (1 on two cores, 0 = none on one core)
    tol: 0.0                          # BnB tolerances: certified when gap <= max(tol, rel_tol * objective)
    rel_tol: 0.01
    max_iterations: 1000000           # BnB boxes per search at most
    multistart: false                 # BnB grid-started ascents (slow: off in real time)
    # deadlines: published when the window's work is done, or deadline_s after its last event
    deadline_s: 0.1                   # seconds; 0: no deadline (wait for all the work)
    # solver processes: (pool_size + global_workers) * numba_threads <= cores (auto fits)
    pool_size: 1
    numba_threads: 1
    max_in_flight: 16
    drop_policy: drop_oldest          # drop_oldest | block
    scheduler_address: ""             # a Dask scheduler instead of the embedded pool (no global search there)
    # output
    frame_id: ""                      # empty: the events' frame_id
    publish_image: false
    twist_topic: ~/angular_velocity
    covariance_topic: ~/angular_velocity_cov
    certificate_topic: ~/certificate
    image_topic: ~/image
    diagnostics_topic: /diagnostics
    diagnostics_period_s: 1.0
    shutdown_timeout_s: 1.0           # on SIGINT/SIGTERM: seconds to finish the windows in flight
