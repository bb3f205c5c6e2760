"""``python -m ehf``: see :mod:`ehf.apps.cli`."""

import sys

from ehf.apps.cli import main

sys.exit(main())
