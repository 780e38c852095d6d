"""``python -m qavoid``: the same command line as the ``qavoid`` console script (:mod:`qavoid.cli`)."""
import sys

from qavoid.cli import main

sys.exit(main())
