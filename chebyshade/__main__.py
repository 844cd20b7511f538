"""``python -m chebyshade``: the ``chebyshade`` command line."""
import sys

from .gen.cli import main

sys.exit(main())
