"""Regenerate the shipped example data in msg_examples/ (run from the repository root)."""

from bayes_cad_ros.io.bag import write_contacts
from bayes_cad_ros.problems.calibration import write_paper_contacts
from bayes_cad_ros.problems.contacts import load_contacts_yaml

WITH_READINGS = """# One contact message with the arm's joint readings inside (sensor_msgs/JointState on `contacts`).
# header.frame_id: the touched face (a face name of the scene); header.stamp: the time of contact;
# name/position: the joint readings (rad) at contact.
header: {{stamp: {{sec: 0, nanosec: 0}}, frame_id: "{face}"}}
name: [{names}]
position: [{positions}]
"""

FROM_JOINT_STATES = """# A contact message without readings: the node takes the arm's configuration from `joint_states`
# at header.stamp, interpolating between the two bracketing joint-state messages (both within
# the node's time_tolerance of the stamp), and rejects the contact otherwise.
contact:
  header: {{stamp: {{sec: 12, nanosec: 500000000}}, frame_id: "{face}"}}
  name: []
  position: []
joint_states:                  # two bracketing messages on `joint_states` (several publishers may each send some joints)
  - header: {{stamp: {{sec: 12, nanosec: 498000000}}, frame_id: ""}}
    name: [{names}]
    position: [{positions}]
  - header: {{stamp: {{sec: 12, nanosec: 502000000}}, frame_id: ""}}
    name: [{names}]
    position: [{positions}]
"""

if __name__ == "__main__":
    import sys
    if "--regenerate" in sys.argv:       # re-run the IK (floating-point noise changes the readings' last digits)
        write_paper_contacts("msg_examples/paper_contacts.yaml")
    contacts = load_contacts_yaml("msg_examples/paper_contacts.yaml")
    write_contacts("msg_examples/paper_contacts.mcap", contacts)
    c = contacts[0]
    fmt = dict(face=c.face, names=", ".join(c.joint_names), positions=", ".join(repr(float(v)) for v in c.positions))
    with open("msg_examples/contact_with_readings.yaml", "w") as f:
        f.write(WITH_READINGS.format(**fmt))
    with open("msg_examples/contact_from_joint_states.yaml", "w") as f:
        f.write(FROM_JOINT_STATES.format(**fmt))
    print("wrote msg_examples/{paper_contacts.yaml, paper_contacts.mcap, contact_with_readings.yaml, "
          "contact_from_joint_states.yaml}")
