"""``python -m etmav``: the ``etmav`` command."""

import sys

from etmav.tools.cli import main

sys.exit(main())
