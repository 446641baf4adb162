# One contact message with the arm's joint readings inside (sensor_msgs/JointState on `contacts`).
# header.frame_id: the touched face (a face name of the scene); header.stamp: the time of contact;
# name/position: the joint readings (rad) at contact.
header: {stamp: {sec: 0, nanosec: 0}, frame_id: "+x"}
name: [j1, j2, j3, j4, j5, j6]
position: [-0.25040334503197215, 0.771691402269216, 1.8117863930252258, -0.7296013240101906, 1.1495630659350162, 0.0]
