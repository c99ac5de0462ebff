"""``python -m lfdlog.cli``: the ``lfdlog`` command."""

from __future__ import annotations

import sys

from . import main

sys.exit(main())
