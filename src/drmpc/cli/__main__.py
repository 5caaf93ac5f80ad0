"""``python -m drmpc.cli``: the ``drmpc`` command."""

import sys

from drmpc.cli import main

sys.exit(main())
