"""``python -m quatpose.cli``: the ``quatpose`` command line."""
import sys

from . import main

sys.exit(main())
