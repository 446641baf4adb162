# The paper's kinematics inversion example (Mekhnacha, Mazer & Bessiere 2001, section 6), SI units.
# Two Staubli RX90 arms each hold a 0.1 m cube; face +z of the left cube must lie on face +z of the
# right cube.  The right arm's joint zeros are five times less accurate (0.05 rad vs 0.01 rad): the
# most probable solution uses the task's redundancy to keep the right arm coiled.
scene:
  name: paper_two_arm_ik
  root: world
  description: most precise face-on-face placement with two uncertain arms (paper section 6)

robots:
  left:
    dh:
      joints:
        - {name: left_j1, d: 0.42, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: left_j2, d: 0.0, a: 0.45, alpha: 0, offset: -pi/2}
        - {name: left_j3, d: 0.0, a: 0.0, alpha: pi/2, offset: pi/2}
        - {name: left_j4, d: 0.45, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: left_j5, d: 0.0, a: 0.0, alpha: pi/2, offset: 0}
        - {name: left_j6, d: 0.085, a: 0.0, alpha: 0, offset: 0}
    base: {parent: world, pose: [0, 0, 0, 0, 0, 0]}
    joint_zero: {type: gaussian, mu: 0.0, sigma: 0.01}
    limits: {default: [-2.9670597283903604, 2.9670597283903604]}     # +-170 deg
    joints: unknown            # the 12 joint angles are the unknowns X
    tool_frame: left/flange
  right:
    dh:
      joints:
        - {name: right_j1, d: 0.42, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: right_j2, d: 0.0, a: 0.45, alpha: 0, offset: -pi/2}
        - {name: right_j3, d: 0.0, a: 0.0, alpha: pi/2, offset: pi/2}
        - {name: right_j4, d: 0.45, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: right_j5, d: 0.0, a: 0.0, alpha: pi/2, offset: 0}
        - {name: right_j6, d: 0.085, a: 0.0, alpha: 0, offset: 0}
    base: {parent: world, pose: [1.2, 0, 0, 0, 0, pi]}
    joint_zero: {type: gaussian, mu: 0.0, sigma: 0.05}
    limits: {default: [-2.9670597283903604, 2.9670597283903604]}
    joints: unknown
    tool_frame: right/flange

entities:                      # cube faces: frame z = outward normal
  left_cube/+z: {type: face, rectangle: [0.05, 0.05]}
  left_cube/-z: {type: face, rectangle: [0.05, 0.05]}
  left_cube/+x: {type: face, rectangle: [0.05, 0.05]}
  left_cube/-x: {type: face, rectangle: [0.05, 0.05]}
  left_cube/+y: {type: face, rectangle: [0.05, 0.05]}
  left_cube/-y: {type: face, rectangle: [0.05, 0.05]}
  right_cube/+z: {type: face, rectangle: [0.05, 0.05]}
  right_cube/-z: {type: face, rectangle: [0.05, 0.05]}
  right_cube/+x: {type: face, rectangle: [0.05, 0.05]}
  right_cube/-x: {type: face, rectangle: [0.05, 0.05]}
  right_cube/+y: {type: face, rectangle: [0.05, 0.05]}
  right_cube/-y: {type: face, rectangle: [0.05, 0.05]}

links:
  left_cube: {parent: left/flange, child: left_cube, pose: {tz: 0.05}}   # cube centre 0.05 m along the flange z axis
  left_cube/+z: {parent: left_cube, child: left_cube/+z, pose: {tz: 0.05}}
  left_cube/-z: {parent: left_cube, child: left_cube/-z, pose: {tz: -0.05, rx: pi}}
  left_cube/+x: {parent: left_cube, child: left_cube/+x, pose: {tx: 0.05, ry: pi/2}}
  left_cube/-x: {parent: left_cube, child: left_cube/-x, pose: {tx: -0.05, ry: -pi/2}}
  left_cube/+y: {parent: left_cube, child: left_cube/+y, pose: {ty: 0.05, rx: -pi/2}}
  left_cube/-y: {parent: left_cube, child: left_cube/-y, pose: {ty: -0.05, rx: pi/2}}
  right_cube: {parent: right/flange, child: right_cube, pose: {tz: 0.05}}   # cube centre 0.05 m along the flange z axis
  right_cube/+z: {parent: right_cube, child: right_cube/+z, pose: {tz: 0.05}}
  right_cube/-z: {parent: right_cube, child: right_cube/-z, pose: {tz: -0.05, rx: pi}}
  right_cube/+x: {parent: right_cube, child: right_cube/+x, pose: {tx: 0.05, ry: pi/2}}
  right_cube/-x: {parent: right_cube, child: right_cube/-x, pose: {tx: -0.05, ry: -pi/2}}
  right_cube/+y: {parent: right_cube, child: right_cube/+y, pose: {ty: 0.05, rx: -pi/2}}
  right_cube/-y: {parent: right_cube, child: right_cube/-y, pose: {ty: -0.05, rx: pi/2}}
  task:                        # face-on-face: Gaussians on tz, rx, ry; tx, ty, rz free within the overlap
    parent: left_cube/+z
    child: right_cube/+z
    distribution:
      tz: {type: gaussian, mu: 0.0, sigma: 0.0005}
      rx: {type: gaussian, mu: 0.0, sigma: 0.01}
      ry: {type: gaussian, mu: 0.0, sigma: 0.01}

problem:
  kind: ik
  task: task                   # its constrained parameters are reported as the predicted precision

solver:
  seed: 0
  # schedule for this scene, measured against the defaults over seeds 0-19 (each MAP judged on one
  # 4096-sample set): annealing alpha 0.7 (13.3 instead of 17.5 GA generations), 64 samples per
  # point in the refinement, one refinement start (the second start's basin won by 0.05-0.22 log
  # units in 5 of seeds 0-9); mean log posterior -12.55 vs -12.59 (min -13.05 vs -13.74), every
  # MAP beats the best of the 20 nominal IK solutions (-13.98) with tz std <= half their median;
  # alpha 0.6 / 0.65, n_max 32, t_start 1.5 / 2 were worse (mean -13.05 / -12.81 / -12.75 / -12.74 / -12.70)
  n_refine: 64
  refine_starts: 1
  ga:
    alpha: 0.7
