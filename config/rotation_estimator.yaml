# Parameters of the rotation_estimator node (cm_bnb_ros): a DAVIS240C calibration and the
# real-time overrides, nothing that equals a default (every parameter, its default and range:
# `ros2 param describe /rotation_estimator <name>`, docs/parameters.md).
# Use: rotation_estimator --ros-args --params-file config/rotation_estimator.yaml
#
# Without this file the node solves every window by the certified branch-and-bound (the
# library's defaults, not real time). These overrides make it real time on 2 cores: each
# 10 ms window is solved first by the fast local path (warm-started Newton ascent of the
# smooth contrast on at most 3000 events, a few ms) in one of two workers and published
# within deadline_s (0.1 s) of its end; where cores are left (3 or more), the global search
# (anytime BnB seeded with that estimate) runs in low-priority workers on them and reports
# its certificate on ~/certificate (on 2 cores: none; -p pool_size:=1 gives it the second).
rotation_estimator:
  ros__parameters:
    # calibration (camera_info_topic empty): pixels, plumb_bob k1 k2 p1 p2 k3
    fx: 199.092366542
    fy: 198.82882047
    cx: 132.192071378
    cy: 110.712660011
    width: 240
    height: 180
    distortion: [-0.368436311798, 0.150947243557, -0.000296130534385, -0.000759431726241, 0.0]
    # real time: a capped local first solve, the global search on the cores left
    pool_size: 2                      # first-solve workers; the second takes a window while
                                      # the first is busy (bursts, a loaded machine); default 1
    max_events: 3000                  # cap per window (uniform random subset); default: none
    method: gd                        # the first solve: local (default: bnb-continuous)
    max_evaluations: 20               # gd: objective evaluations per window (default 60)
    multistart: false                 # BnB grid-started ascents: too slow for real time
    global_method: bnb-continuous     # the global search after each first solve (default none)
