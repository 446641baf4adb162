# The paper's calibration example (Mekhnacha, Mazer & Bessiere 2001, section 7), SI units.
# A box on the table (z = 0), its pose (x, y, alpha) and sizes (sx, sy, sz) unknown, touched by the
# probe of a Staubli RX90 whose six joint zeros are uncertain (shared by every contact).
scene:
  name: paper_calibration
  root: world
  description: box pose and size from ten touch-probe contacts (paper section 7)

unknowns:                      # X: the box; uniform prior over a stated box
  x:     {prior: {type: uniform, low: 0.80, high: 1.00}, unit: m}     # centre of the bottom face
  y:     {prior: {type: uniform, low: -1.00, high: -0.80}, unit: m}
  alpha: {prior: {type: uniform, low: 0.50, high: 1.10}, unit: rad}   # yaw
  sx:    {prior: {type: uniform, low: 0.25, high: 0.35}, unit: m}     # distances between opposite faces
  sy:    {prior: {type: uniform, low: 0.25, high: 0.35}, unit: m}
  sz:    {prior: {type: uniform, low: 0.25, high: 0.35}, unit: m}

robots:
  arm:                         # frames arm/base, and per contact c<k>/j1..j6, c<k>/tip
    dh:                        # standard DH, theta_i = q_i + offset_i + delta_i
      joints:
        - {name: j1, d: 0.42, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: j2, d: 0.0, a: 0.45, alpha: 0, offset: -pi/2}
        - {name: j3, d: 0.0, a: 0.0, alpha: pi/2, offset: pi/2}
        - {name: j4, d: 0.45, a: 0.0, alpha: -pi/2, offset: 0}
        - {name: j5, d: 0.0, a: 0.0, alpha: pi/2, offset: 0}
        - {name: j6, d: 0.085, a: 0.0, alpha: 0, offset: 0}
    base: {parent: world, pose: {tx: 0.55, ty: -0.55}}
    tool: {tz: 0.10}           # probe tip 0.10 m along the flange z axis
    joint_zero: {type: gaussian, mu: 0.0, sigma: 0.01}
    limits: {default: [-2.9670597283903604, 2.9670597283903604]}     # +-170 deg
    joints: measured           # readings come with each contact

entities:                      # faces: frame z = outward normal, rectangles by half sizes
  +x:  {type: face, rectangle: [0.5*sy, 0.5*sz]}
  -x:  {type: face, rectangle: [0.5*sy, 0.5*sz]}
  +y:  {type: face, rectangle: [0.5*sx, 0.5*sz]}
  -y:  {type: face, rectangle: [0.5*sx, 0.5*sz]}
  top: {type: face, rectangle: [0.5*sx, 0.5*sy]}

links:
  box_on_table: {parent: world, child: box, pose: {tx: x, ty: y, rz: alpha}}
  box/+x:  {parent: box, child: +x,  pose: {tx: 0.5*sx,  tz: 0.5*sz, ry: pi/2}}
  box/-x:  {parent: box, child: -x,  pose: {tx: -0.5*sx, tz: 0.5*sz, rx: pi, ry: -pi/2, rz: -pi}}
  box/+y:  {parent: box, child: +y,  pose: {ty: 0.5*sy,  tz: 0.5*sz, rx: -pi/2, rz: -pi}}
  box/-y:  {parent: box, child: -y,  pose: {ty: -0.5*sy, tz: 0.5*sz, rx: pi/2}}
  box/top: {parent: box, child: top, pose: {tz: sz}}

measurements:
  contacts:                    # one sensor_msgs/JointState per contact, header.frame_id = face
    kind: touch_probe
    robot: arm
    faces: [+x, -x, +y, -y, top]
    distribution:              # tip distance along the face normal: the non-overlap law (7.3)
      tz: {type: half_gaussian, sigma: 0.0005}

problem:
  kind: calibration
  estimate: [box]              # published as a pose with covariance

solver:
  seed: 0

suggest:                       # bayes-cad suggest / ~/suggest_contacts: where to touch next, and when to stop
  target: all                  # all unknowns, or a list such as [sx, sy, sz]
  target_std: {x: 0.002, y: 0.002, alpha: 0.005, sx: 0.002, sy: 0.002, sz: 0.002}   # stop rule (m, rad)
  n: 5                         # suggestions returned (a greedy sequence)
  max_tilt_deg: 45             # tool axis up to this from the face's inward normal
  stand_off: 0.020             # m before the contact along the tool axis
  floor_z: 0.0                 # the table: the arm and probe stay above it
  ik_starts:                   # elbow-up, wrist-down RX90 configurations (joint 1 turned towards each target)
    - [0.0, 0.3, 0.6, 0.0, 0.8, 0.0]
    - [0.0, -0.3, 1.2, 0.0, 0.5, 0.0]
    - [0.0, 0.6, 0.2, 0.0, 1.3, 0.0]
  seed: 0
