"""The project's own error types: what a user's input can cause, as opposed to a bug.

Every error that bad input (a scene file, a contact file or message, a bag, a result
document, a command line) can raise derives from :class:`BayesCadError`, so the command
line reports exactly these as one message and lets anything else (a bug) through with
its traceback.  The concrete classes live beside the code that raises them
(``SceneError`` in :mod:`bayes_cad_ros.scene.schema`, ``ContactFileError`` and
``ContactError`` in :mod:`bayes_cad_ros.problems.contacts`, ``BagError`` in
:mod:`bayes_cad_ros.io.bag`); each also keeps the builtin base it had before
(``ValueError`` or ``RuntimeError``) so existing ``except`` clauses keep working.  The
engine's ``GraphError`` (a ``ValueError`` of :mod:`bayes_cad_ros.core.graph`) stays in the
core, which imports nothing of this package's shell.
"""


class BayesCadError(Exception):
    """Base of every error caused by the user's input (never by a bug)."""
