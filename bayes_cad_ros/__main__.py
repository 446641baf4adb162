"""``python -m bayes_cad_ros``: the ``bayes-cad`` command line."""

import sys

from .cli import main

sys.exit(main())
