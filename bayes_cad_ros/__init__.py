"""The Bayesian CAD modeler of Mekhnacha, Mazer & Bessière (2001) as a ROS 2 package.

Layers, each importing only the ones below it:

* :mod:`bayes_cad_ros.core`: the engine (kinematic graphs, Monte Carlo objective, GA,
  refinement, posterior), numpy and scipy (numba for the compiled kernels, threadpoolctl
  for the BLAS thread count, both imported on first use);
* :mod:`bayes_cad_ros.problems`: problems and their reports on core types (calibration,
  self-calibration, IK precision, contacts and their validation, frame estimates, display
  geometry, workcell design, where to touch next);
* :mod:`bayes_cad_ros.scene`: YAML scene files -> typed specs -> kinematic graphs;
* :mod:`bayes_cad_ros.io`: MCAP files without rclpy; :mod:`bayes_cad_ros.safe_input`: every
  untrusted file read (regular files only, sizes capped, strict YAML);
* :mod:`bayes_cad_ros.api`: one entry point per job (:func:`~bayes_cad_ros.api.solve_scene`);
* :mod:`bayes_cad_ros.session` and :mod:`bayes_cad_ros.ros`: the node (its ROS-free logic,
  and the thin ROS shell); :mod:`bayes_cad_ros.cli`: the ``bayes-cad`` command line.
"""
