"""MCAP session files without rclpy, through the public APIs of ``mcap``, ``mcap_ros2`` and ``rosbags``.

``msgdefs`` (schemas and CDR of plain data from rosbags' ROS 2 Jazzy types), ``bag``
(reading, writing, recovering a cut-off file), ``recorder`` (the node's durable session file),
``contacts`` (:func:`~bayes_cad_ros.io.contacts.load_contacts`: a YAML or MCAP contact file, also
:func:`bayes_cad_ros.api.load_contacts`).
"""
