# Robot self-calibration from touch-probe contacts (issue 11), SI units.
# The RX90 of paper_calibration.yaml (standard DH, theta_i = q_i + offset_i + zero_i), base at the world
# origin, touching four datum spheres with a probe; the arm's joint zeros, its probe tip in the flange
# frame, and the DH a of joint 2 and d of joint 4 are the unknowns.  The spheres' true centres are known
# to 0.05 mm per axis: free variables, integrated over, not fixed.
#
# The same problem is built in Python by bayes_cad_ros.problems.self_calibration.build_graph (frame,
# link and variable names are the same); test/test_self_calibration.py checks this file's geometry
# against it and test/test_selfcal_scene.py that the loaded graph gives the same objective values.
# Solve:  bayes-cad solve config/scenes/rx90_self_calibration.yaml --contacts msg_examples/rx90_selfcal_contacts.yaml --json r.json
# Export: bayes-cad export-urdf config/scenes/rx90_self_calibration.yaml --result r.json -o calibrated.urdf
scene:
  name: rx90_self_calibration
  root: world
  description: RX90 joint zeros, a2, d4 and probe tip from touches on four datum spheres (issue 11)

unknowns:                      # X: absolute values, Gaussian priors (GA box +-6 sigma)
  zero_j1: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  zero_j2: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  zero_j3: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  zero_j4: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  zero_j5: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  zero_j6: {prior: {type: gaussian, mu: 0.0, sigma: 0.01}, unit: rad}
  tool_tx: {prior: {type: gaussian, mu: 0.0, sigma: 0.001}, unit: m}     # probe tip in the flange frame
  tool_ty: {prior: {type: gaussian, mu: 0.0, sigma: 0.001}, unit: m}
  tool_tz: {prior: {type: gaussian, mu: 0.10, sigma: 0.001}, unit: m}
  a2:      {prior: {type: gaussian, mu: 0.45, sigma: 0.0005}, unit: m}   # DH a of joint 2
  d4:      {prior: {type: gaussian, mu: 0.45, sigma: 0.0005}, unit: m}   # DH d of joint 4

free:                          # L: true sphere centres, N(nominal, 0.05 mm) per axis
  sphere_a_x: {prior: {type: gaussian, mu: 0.60, sigma: 0.00005}, unit: m}
  sphere_a_y: {prior: {type: gaussian, mu: 0.30, sigma: 0.00005}, unit: m}
  sphere_a_z: {prior: {type: gaussian, mu: 0.15, sigma: 0.00005}, unit: m}
  sphere_b_x: {prior: {type: gaussian, mu: 0.70, sigma: 0.00005}, unit: m}
  sphere_b_y: {prior: {type: gaussian, mu: -0.35, sigma: 0.00005}, unit: m}
  sphere_b_z: {prior: {type: gaussian, mu: 0.25, sigma: 0.00005}, unit: m}
  sphere_c_x: {prior: {type: gaussian, mu: 0.45, sigma: 0.00005}, unit: m}
  sphere_c_y: {prior: {type: gaussian, mu: 0.05, sigma: 0.00005}, unit: m}
  sphere_c_z: {prior: {type: gaussian, mu: 0.55, sigma: 0.00005}, unit: m}
  sphere_d_x: {prior: {type: gaussian, mu: 0.40, sigma: 0.00005}, unit: m}
  sphere_d_y: {prior: {type: gaussian, mu: -0.15, sigma: 0.00005}, unit: m}
  sphere_d_z: {prior: {type: gaussian, mu: 0.05, sigma: 0.00005}, unit: m}

robots:
  arm:                         # frames arm/base, and per contact c<k>/j1..j6, c<k>/tip
    dh:                        # d, a, alpha, offset: numbers or affine expressions of unknowns
      joints:
        - {name: j1, d: 0.42, a: 0.0, alpha: -pi/2, offset: zero_j1}
        - {name: j2, d: 0.0, a: a2, alpha: 0, offset: -pi/2 + zero_j2}
        - {name: j3, d: 0.0, a: 0.0, alpha: pi/2, offset: pi/2 + zero_j3}
        - {name: j4, d: d4, a: 0.0, alpha: -pi/2, offset: zero_j4}
        - {name: j5, d: 0.0, a: 0.0, alpha: pi/2, offset: zero_j5}
        - {name: j6, d: 0.085, a: 0.0, alpha: 0, offset: zero_j6}
    base: {parent: world, pose: {tx: 0.0, ty: 0.0}}                    # at the world origin
    tool: {tx: tool_tx, ty: tool_ty, tz: tool_tz}                      # the probe tip: expressions of unknowns
    joint_zero: none           # the zeros are unknowns (in the offsets): no free joint-zero variables
    limits: {default: [-2.9670597283903604, 2.9670597283903604]}     # +-170 deg
    joints: measured           # readings come with each contact

entities:
  sphere_a: {type: sphere, radius: 0.0125}
  sphere_b: {type: sphere, radius: 0.0125}
  sphere_c: {type: sphere, radius: 0.0125}
  sphere_d: {type: sphere, radius: 0.0125}

links:                         # each sphere centre at its free position in the world
  sphere_a/place: {parent: world, child: sphere_a, pose: {tx: sphere_a_x, ty: sphere_a_y, tz: sphere_a_z}}
  sphere_b/place: {parent: world, child: sphere_b, pose: {tx: sphere_b_x, ty: sphere_b_y, tz: sphere_b_z}}
  sphere_c/place: {parent: world, child: sphere_c, pose: {tx: sphere_c_x, ty: sphere_c_y, tz: sphere_c_z}}
  sphere_d/place: {parent: world, child: sphere_d, pose: {tx: sphere_d_x, ty: sphere_d_y, tz: sphere_d_z}}

measurements:
  contacts:                    # one sensor_msgs/JointState per contact, header.frame_id = the sphere
    kind: touch_probe
    robot: arm
    artefacts: [sphere_a, sphere_b, sphere_c, sphere_d]   # faces, spheres or cylinders a contact may touch
    distribution:              # `distance` (point-on-sphere / point-on-cylinder); `tz` for faces
      distance: {type: gaussian, mu: 0.0, sigma: 0.00005}

problem:
  kind: self_calibration       # the result carries identifiability and tcp_error_map
  robot: arm
  tcp_error_map:               # predicted 95 % tip error over a grid (robot base frame), tool straight down
    volume: [[0.40, 0.75], [-0.40, 0.35], [0.10, 0.55]]
    shape: [4, 4, 3]
    level: 0.95
  export: {tool_link: tool}    # bayes-cad export-urdf: the probe tip's link name

solver:                        # = problems.self_calibration.default_options(); see its docstring
  seed: 0
  ga: {t_start: 10.0, dT: 10.0}
  n_refine: 32
  refine_iterations: 25
  n_posterior: 16
  posterior_draws: 1000
  n_final: 256

suggest:                       # bayes-cad suggest / ~/suggest_contacts: where to touch next, and when to stop
  target: tcp_error            # the predicted RMS tip error over problem.tcp_error_map's volume (tool <= 60 deg off down)
  target_std: 0.0002           # stop rule: 0.2 mm RMS
  n: 5
  max_tilt_deg: 40             # stylus up to this from the sphere's inward normal
  stand_off: 0.020
  floor_z: 0.0
  ik_starts:
    - [0.0, 0.3, 0.6, 0.0, 0.8, 0.0]
    - [0.0, -0.3, 1.2, 0.0, 0.5, 0.0]
    - [0.0, 0.6, 0.2, 0.0, 1.3, 0.0]
  seed: 0
