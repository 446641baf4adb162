# Self-calibration contacts of one simulated RX90 (tools/make_selfcal_contacts.py --seed 2024, simulator
# bayes_cad_ros/benchmarks/sim_selfcal.py, independent of the solver): 12 contacts on the four datum
# spheres of config/scenes/rx90_self_calibration.yaml, stylus tilted up to 40 deg off the normal, touch
# triggered at r + N(0, 0.05 mm), true joint readings.  The true parameters are in rx90_selfcal_truth.yaml.
# Layout: one sensor_msgs/JointState per contact; header.frame_id is the touched sphere, position the
# joint readings (rad).
- header: {stamp: {sec: 0, nanosec: 0}, frame_id: "sphere_a"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [0.5204059213766223, 0.8997458494189363, 1.5522617692575995, -0.5154897937060348, 0.5666748002693982, 2.6283993764301883]
- header: {stamp: {sec: 1, nanosec: 0}, frame_id: "sphere_a"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [0.6523809036731896, 0.9775180923911959, 1.530925915298516, 2.0652780100666472, -0.8133159544362227, 0.4291068359651149]
- header: {stamp: {sec: 2, nanosec: 0}, frame_id: "sphere_a"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [0.3545311322151625, 1.4147671799472503, 0.6857339317069306, 0.4207787899939839, 2.039721197902983, 0.5824076808507019]
- header: {stamp: {sec: 10, nanosec: 0}, frame_id: "sphere_b"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.7060335692031794, 1.0574071109947427, 1.2780673111571286, 1.5507344557387892, 1.146391508126884, 1.552253710488638]
- header: {stamp: {sec: 11, nanosec: 0}, frame_id: "sphere_b"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.5011443016164914, 1.1060482986298252, 0.8316855142472424, 0.11564082883696214, 1.4334913021564617, 2.5988572421073393]
- header: {stamp: {sec: 12, nanosec: 0}, frame_id: "sphere_b"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.628401480328503, 1.447089125289322, 0.3406553785957773, 0.7738552839091182, 2.033905040861214, -0.5280676058338636]
- header: {stamp: {sec: 20, nanosec: 0}, frame_id: "sphere_c"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.24737966663718725, -0.07603062186976706, 2.09213125936812, 1.1299692679767546, 1.0696941970368954, -0.4876182004018701]
- header: {stamp: {sec: 21, nanosec: 0}, frame_id: "sphere_c"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.306699034178449, -0.03545133093946706, 2.20195272198616, 1.510882231173074, 1.1922980620028039, 0.012136178923086938]
- header: {stamp: {sec: 22, nanosec: 0}, frame_id: "sphere_c"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [0.5037496003709321, 0.15730838458306007, 1.939944950453265, -1.092329682477434, 1.5883144811851828, 0.042064026636325025]
- header: {stamp: {sec: 30, nanosec: 0}, frame_id: "sphere_d"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.4301404146108827, 0.9472768927451582, 2.2317990639922174, -0.2663938263236192, -0.5343547475310677, -0.9129104244625843]
- header: {stamp: {sec: 31, nanosec: 0}, frame_id: "sphere_d"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [0.013184918064990114, 1.1362273294586585, 1.8884378102301405, 1.9753343674919712, -1.0605178661363364, 0.3841553219334428]
- header: {stamp: {sec: 32, nanosec: 0}, frame_id: "sphere_d"}
  name: [j1, j2, j3, j4, j5, j6]
  position: [-0.500749994209595, 0.9981172997706746, 1.8445768461236725, 0.44552226015890817, 0.751953302228662, -1.2220321622496946]
