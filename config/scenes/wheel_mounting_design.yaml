# Workcell design for maximum accuracy: the paper's Figure 5 (Mekhnacha, Mazer & Bessiere 2001), SI units.
# Where to put an RX90 (joint zeros ~ N(0, 0.01 rad)) so that a nut-runner 0.15 m along its flange z axis
# tightens the five bolts of a wheel hub with the highest probability.  The hub face is the plane x = 1.0 m
# (outward normal -x, centre (1.0, 0, 0.5)); the bolts lie on a 114.3 mm pitch circle at 90 deg + k 72 deg
# (in the face plane, from +y towards +z).  The joint zeros are SHARED by the five bolts (one robot): the
# objective is the probability that all five are done within tolerance, integrated over the joint zeros.
#
# Python builds the same problem: bayes_cad_ros.problems.design.wheel_mounting_problem() (the tests check
# that the numbers below agree with it).  Sections `unknowns`, `robots` (but see `base` and `joints`),
# `entities` and `links` are in the current scene format; `design` and `problem.kind: design` are new.
scene:
  name: wheel_mounting_design
  root: world
  description: place an RX90 to tighten five wheel bolts with the highest probability (paper Figure 5)

unknowns:                        # the placement of the robot base on the floor
  base_x: {prior: {type: uniform, low: 0.2, high: 0.8}, unit: m}
  base_y: {prior: {type: uniform, low: -0.6, high: 0.6}, unit: m}
  base_yaw: {prior: {type: uniform, low: -pi, high: pi}, unit: rad}

robots:
  robot:
    dh:
      joints:
        - {name: j1, d: 0.42, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: j2, d: 0.0, a: 0.45, alpha: 0, offset: -pi/2}
        - {name: j3, d: 0.0, a: 0.0, alpha: pi/2, offset: pi/2}
        - {name: j4, d: 0.45, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: j5, d: 0.0, a: 0.0, alpha: pi/2, offset: 0}
        - {name: j6, d: 0.085, a: 0.0, alpha: 0, offset: 0}
    base: {parent: world, pose: {tx: base_x, ty: base_y, rz: base_yaw}}   # NEW: expressions of unknowns
    tool: {tz: 0.15}                                                       # the nut-runner
    joint_zero: {type: gaussian, mu: 0.0, sigma: 0.01}
    limits: {default: [-2.9670597283903604, 2.9670597283903604]}           # +-170 deg
    joints: per_target         # NEW: one chain per design target (unknowns <target>_j1..j6), shared zeros
    tool_frame: robot/tool

entities:
  hub_face:                    # display only: the hub face, outward normal -x
    type: face
    vertices: [[0.2, 0.0], [0.1414, 0.1414], [0.0, 0.2], [-0.1414, 0.1414], [-0.2, 0.0], [-0.1414, -0.1414],
               [0.0, -0.2], [0.1414, -0.1414]]

links:
  hub: {parent: world, child: hub, pose: {tx: 1.0, tz: 0.5, ry: pi/2}}   # hub frame: z = +x, into the hub
  hub/face: {parent: hub, child: hub_face, pose: {rx: pi}}
  # bolt frames (tool frame targets): hub frame turned by nothing, on the pitch circle r = 0.05715 m;
  # bolt k at angle a = 90 + 72 k deg sits at world (1.0, r cos a, 0.5 + r sin a) = hub (-r sin a, r cos a, 0)
  bolt0: {parent: hub, child: bolt0, pose: {tx: -0.05715, ty: 0.0}}
  bolt1: {parent: hub, child: bolt1, pose: {tx: -0.01766032122852825, ty: -0.054352879906268026}}
  bolt2: {parent: hub, child: bolt2, pose: {tx: 0.04623532122852824, ty: -0.03359192716851485}}
  bolt3: {parent: hub, child: bolt3, pose: {tx: 0.046235321228528255, ty: 0.03359192716851483}}
  bolt4: {parent: hub, child: bolt4, pose: {tx: -0.01766032122852823, ty: 0.05435287990626803}}

design:                        # NEW section
  robot: robot
  placement: [base_x, base_y, base_yaw]
  targets: [bolt0, bolt1, bolt2, bolt3, bolt4]
  task_distribution:           # the tool frame in each target frame: the tolerances as laws, spin free
    tx: {type: gaussian, mu: 0.0, sigma: 0.0005}
    ty: {type: gaussian, mu: 0.0, sigma: 0.0005}
    tz: {type: gaussian, mu: 0.0, sigma: 0.0005}
    rx: {type: gaussian, mu: 0.0, sigma: 0.01}
    ry: {type: gaussian, mu: 0.0, sigma: 0.01}
    rz: {type: uniform, low: -pi, high: pi}
  hub: {frame: hub_face, radius: 0.2}          # the person's choice faces it; the pictures draw it
  comparisons:
    person: {distance: 0.6}                    # centred in front of the hub, 0.6 m away, facing it
    manipulability: {grid: 41}                 # max over placements of the smallest Yoshikawa manipulability
  heat_map: {grid: 15, draws: 2000}
  draws: 10000                                 # joint-zero draws of each judged placement's 95 % errors
  options: {n_samples: 256, n_final: 2048, population: 40, generations: 8, elites: 10, finalists: 5}

problem:
  kind: design                 # NEW kind

solver:
  seed: 0
