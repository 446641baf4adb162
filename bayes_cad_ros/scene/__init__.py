"""Scene files: YAML -> typed specs -> kinematic graphs.

:func:`~bayes_cad_ros.scene.loader.load_scene` reads a file, runs one parser per top-level
section (:data:`~bayes_cad_ros.scene.sections.SECTIONS`) into the dataclasses of
:mod:`~bayes_cad_ros.scene.specs`, and returns a :class:`~bayes_cad_ros.scene.scene.Scene`,
whose :class:`~bayes_cad_ros.scene.scene.GraphBuilder` builds the graph (contacts added one
at a time).  :mod:`~bayes_cad_ros.scene.schema` gives every value its key path for errors.
"""
