# A contact message without readings: the node takes the arm's configuration from `joint_states`
# at header.stamp, interpolating between the two bracketing joint-state messages (both within
# the node's time_tolerance of the stamp), and rejects the contact otherwise.
contact:
  header: {stamp: {sec: 12, nanosec: 500000000}, frame_id: "+x"}
  name: []
  position: []
joint_states:                  # two bracketing messages on `joint_states` (several publishers may each send some joints)
  - header: {stamp: {sec: 12, nanosec: 498000000}, frame_id: ""}
    name: [j1, j2, j3, j4, j5, j6]
    position: [-0.25040334503197215, 0.771691402269216, 1.8117863930252258, -0.7296013240101906, 1.1495630659350162, 0.0]
  - header: {stamp: {sec: 12, nanosec: 502000000}, frame_id: ""}
    name: [j1, j2, j3, j4, j5, j6]
    position: [-0.25040334503197215, 0.771691402269216, 1.8117863930252258, -0.7296013240101906, 1.1495630659350162, 0.0]
