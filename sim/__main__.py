"""``python -m sim``: the simulator's command line (same as ``etmav sim``)."""

import sys

from sim.cli import main

if __name__ == "__main__":
    sys.exit(main())
