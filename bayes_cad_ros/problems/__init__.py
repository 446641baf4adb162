"""Problems and their reports on the engine's types (never on the scene loader's).

``calibration`` (the paper's section 7 example, built in Python), ``self_calibration``
(robot unknowns from touches on spheres, planes and cylinders; identifiability, TCP error
map, least-squares baseline), ``touch`` (the law a probe touch on a face, sphere or
cylinder takes), ``ik`` (predicted precision of a task, arm metrics, nominal IK),
``contacts`` (the touch-probe record, its validation with
:class:`~bayes_cad_ros.problems.contacts.Rejection` categories, YAML files), ``estimates``
(frame poses with REP 103 covariance), ``display`` (the geometry and uncertainty ghosts the
RViz markers and the pictures draw), ``design`` and ``placement`` (workcell design),
``candidates`` and ``suggest`` (where to touch next).
"""
