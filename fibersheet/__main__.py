"""``python -m fibersheet ...``, the same as the ``fibersheet`` command."""

import sys

from .cli import main

sys.exit(main())
