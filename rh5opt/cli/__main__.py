"""``python -m rh5opt.cli``: the ``rh5opt`` command."""

import sys

from rh5opt.cli import main

sys.exit(main())
