"""The node's logic without ROS: inputs validated and counted, a joint-state buffer, solves in a process.

:class:`~bayes_cad_ros.session.session.Session` is what the node calls for every message and
service; :class:`~bayes_cad_ros.session.worker.SolveWorker` runs
:func:`bayes_cad_ros.api.solve_scene` in a spawned process.
"""
