# A pose goal for one arm: the most probable joint solution under the arm's joint-zero
# uncertainty, with per-axis tolerances as laws (not just any solution within tolerance).
# The tool (a 0.10 m probe) must reach the goal frame: position within ~1 mm, tool axis within
# ~0.01 rad of the goal's -z; the spin about the tool axis is free.
scene:
  name: pose_goal
  root: world

robots:
  arm:
    urdf: {path: ../urdf/rx90.urdf, base_link: base_link, tip_link: flange}
    base: {parent: world, pose: [0, 0, 0, 0, 0, 0]}
    tool: {tz: 0.10}
    joint_zero: {type: gaussian, mu: 0.0, sigma: 0.01}
    joints: unknown
    tool_frame: arm/tool

links:
  goal: {parent: world, child: goal, pose: {tx: 0.55, ty: 0.25, tz: 0.30, rx: pi}}
  reach:                       # tool frame in the goal frame; the tolerances are the laws
    parent: goal
    child: arm/tool
    distribution:
      tx: {type: gaussian, mu: 0.0, sigma: 0.001}
      ty: {type: gaussian, mu: 0.0, sigma: 0.001}
      tz: {type: gaussian, mu: 0.0, sigma: 0.001}
      rx: {type: gaussian, mu: 0.0, sigma: 0.01}
      ry: {type: gaussian, mu: 0.0, sigma: 0.01}
      rz: {type: uniform, low: -pi, high: pi}

problem:
  kind: ik
  task: reach

solver:
  seed: 0
