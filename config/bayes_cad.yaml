# Parameters of bayes_cad_node (ros2 run bayes_cad_ros bayes_cad_node --ros-args --params-file config/bayes_cad.yaml)
bayes_cad_node:
  ros__parameters:
    scene_file: config/scenes/paper_calibration.yaml   # relative paths are also searched in the package share
    seed: 0                     # seed of every solve: same seed, same result as `bayes-cad solve`
    joint_state_buffer: 2000    # joint-state samples kept per joint (4 s at 500 Hz)
    max_joints: 256             # joint names kept (least recently updated forgotten first): <= 256 x 2500 x 16 B = 10 MB
    future_tolerance: 5.0       # s: joint states stamped further ahead of the node's clock are rejected (future_stamp)
    joint_states_reliability: best_effort   # best_effort matches sensor-data and reliable publishers; or reliable
    time_tolerance: 0.05        # s: a contact without readings needs joint states within this of its stamp
    pending_timeout: 1.0        # s (wall): how long such a contact waits for the bracketing joint states
    uncertainty_samples: 50     # poses on ~/uncertainty_samples
    recording_path: $ROS_HOME/bayes_cad  # directory (one MCAP per session) or a .mcap file ($ROS_HOME: ~/.ros when
                                         # unset); an existing file is never overwritten (a new name is used); "" disables
    resume_from: ""             # an MCAP session file whose accepted contacts are reloaded at start
    solve_timeout: 600.0        # s a solve may take: then the solver process is killed (and restarted), the call fails
    diagnostics_period: 1.0     # s between diagnostics messages
    ghost_count: 30             # uncertainty "ghosts" (sampled copies of the uncertain parts) on ~/markers
    ghost_mode: all             # all: every ghost at once on ~/markers; cycle: one set at a time on ~/ghosts
    ghost_rate: 10.0            # ghost sets per second in cycle mode (the paper's display)
    calibration_output: ""      # self-calibration scenes: write the calibrated URDF here (.urdf file or directory) after each solve
    # solver.<option> and solver.ga.<option> override the scene's `solver:` block (see config/solver.yaml),
    # e.g.:
    solver:
      ga:
        population: 100
