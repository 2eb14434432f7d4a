"""``python -m app.cli``: the ``groundrisk`` command."""

import sys

from app.cli import main

sys.exit(main())
